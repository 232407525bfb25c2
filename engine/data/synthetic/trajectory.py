"""Camera paths through the room (builder frame, OpenGL camera-to-world), smooth and collision free.

Both paths stay inside the room's free central rectangle (engine.data.synthetic.scene) shrunk by
`CLEARANCE`, at heights between the low furniture plus `CLEARANCE` and the ceiling minus `CLEARANCE`, so the
camera keeps at least `CLEARANCE` metres from every surface; inside a closed room every ray hits geometry.
Orientation is given by a heading and a pitch (no roll) that vary smoothly, as a hand-held camera would.

* lab: a closed loop around the room centre, looking outwards, heading turning once around the room while
  the pitch and heading wander over the furniture. Every coordinate is a trigonometric polynomial of the
  loop angle, so the path is smooth and closed. The loop angle starts from rest, cruises at constant speed
  and comes back to rest at the start (`eased_loop_phase`): one turn needs about 360 deg / (0.85 N) per
  frame while cruising (4.2 deg at N = 100); the motion is close to constant velocity, which is what a
  tracker's motion model predicts.
* practical: an open, loop-free sweep along part of the room, heading turning 100-140 deg in total while
  looking at one long side: partial coverage, as in NeuralRGBD's scans.
"""

from __future__ import annotations

import numpy as np

from engine.data.synthetic.scene import LOW_TOP, Room

CLEARANCE = 0.5  # m from the camera centre to the nearest surface, at least


def look_rotation(heading: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """[N, 3, 3] OpenGL camera-to-world rotations looking along (heading, pitch) radians, Z up, no roll.

    Heading 0 looks along +x, pi/2 along +y; positive pitch looks up. Columns: right, up, back (= -forward).
    """
    forward = np.stack([np.cos(pitch) * np.cos(heading), np.cos(pitch) * np.sin(heading), np.sin(pitch)], -1)
    right = np.stack([np.sin(heading), -np.cos(heading), np.zeros_like(heading)], axis=-1)
    up = np.cross(right, forward)
    return np.stack([right, up, -forward], axis=-1)


def _poses(positions: np.ndarray, heading: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    c2w = np.tile(np.eye(4), (len(positions), 1, 1))
    c2w[:, :3, :3] = look_rotation(heading, pitch)
    c2w[:, :3, 3] = positions
    return c2w


def _height_range(room: Room) -> tuple[float, float]:
    return LOW_TOP + CLEARANCE, room.size[2] - CLEARANCE


def eased_loop_phase(frames: int, ramp: float = 0.15) -> np.ndarray:
    """Loop phase in [0, 1) for each frame: the camera starts from rest, reaches a constant speed after the
    first `ramp` of the sequence (raised-cosine speed ramp) and slows to rest over the last `ramp`, as a
    handheld capture does. A start at full speed would give tracking's constant-velocity prediction a
    whole frame of motion to recover on frame 1."""
    t = np.linspace(0.0, 1.0, 20001)
    speed = 0.5 - 0.5 * np.cos(np.pi * np.clip(np.minimum(t, 1.0 - t) / ramp, 0.0, 1.0))
    travelled = np.concatenate([[0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * np.diff(t))])
    return np.interp(np.arange(frames) / frames, t, travelled / travelled[-1])


def lab_trajectory(room: Room, frames: int, rng: np.random.Generator) -> np.ndarray:
    """[frames, 4, 4] poses on a closed loop around the room centre (see module docstring)."""
    theta = 2 * np.pi * eased_loop_phase(frames)
    start = rng.uniform(0, 2 * np.pi)
    angle = theta + start
    radius = np.minimum(room.free_half_extent - CLEARANCE, [0.45, 0.32]) * rng.uniform(0.75, 1.0, size=2)
    low, high = _height_range(room)
    mid, swing = (low + high) / 2, min(0.15, (high - low) / 2)
    phase = rng.uniform(0, 2 * np.pi, size=3)
    positions = np.stack(
        [radius[0] * np.cos(angle), radius[1] * np.sin(angle), mid + swing * np.sin(2 * theta + phase[0])], axis=-1
    )
    heading = angle + np.radians(6.0) * np.sin(2 * theta + phase[1])
    pitch = np.radians(-22.0) + np.radians(10.0) * np.sin(3 * theta + phase[2])
    return _poses(positions, heading, pitch)


def practical_trajectory(room: Room, frames: int, rng: np.random.Generator) -> np.ndarray:
    """[frames, 4, 4] poses of an open sweep across part of the room (see module docstring)."""
    s = np.linspace(0.0, 1.0, frames)
    side = rng.choice([-1.0, 1.0])  # which long wall the sweep looks at
    half = room.free_half_extent - CLEARANCE
    span = min(half[0], 0.7) * rng.uniform(0.75, 1.0)
    bump = min(half[1], 0.2) * rng.uniform(0.5, 1.0)
    low, high = _height_range(room)
    height = rng.uniform(low + 0.1, high - 0.1)
    phase = rng.uniform(0, 2 * np.pi, size=2)
    direction = rng.choice([-1.0, 1.0])  # walking towards +x or -x
    positions = np.stack(
        [
            direction * span * (2 * s - 1),
            -side * bump * np.sin(np.pi * s),
            height + 0.08 * np.sin(3 * np.pi * s + phase[0]),
        ],
        axis=-1,
    )
    turn = np.radians(rng.uniform(100.0, 140.0))
    heading = side * np.pi / 2 - direction * side * turn * (s - 0.5)
    pitch = np.radians(-25.0) + np.radians(8.0) * np.sin(2.6 * np.pi * s + phase[1])
    return _poses(positions, heading, pitch)
