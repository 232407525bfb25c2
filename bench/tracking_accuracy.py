"""Tracking error per frame against a map built from ground-truth poses: what the tracker costs without drift.

For each F x G (quick preset, F in the board's structure) the map is built as the SLAM loop builds it
(frame 0's initialisation, bundle adjustment every `mapping.every`-th frame, the keyframe ray store), but at
the ground-truth poses and with BA leaving the poses alone. Before each frame's own mapping, it is tracked
against the map so far, starting from the constant-velocity prediction of the two previous ground-truth
poses; at the end every probed frame is tracked once more against the final map. The error of each tracked
pose against its ground truth is the tracker's own error on a map of that age (young) and on the finished
map (final), with no error fed back into the map. A SLAM run's error per frame comes on top of this: `--runs`
prints the frame-to-frame pose error of the raw trajectories (trajectory_raw.txt) of leaderboard run
folders for comparison. Prints numbers, asserts nothing.

    .venv/bin/python bench/tracking_accuracy.py --workdir /tmp/bench [--frames 200 --width 160 --height 120]
        [--fields Dense Sparse] [--renderers "SDF(direct)"] [--set key=value ...] [--every 1]
        [--runs /tmp/bench/runs/lab_200_160x120__SDF_direct___Dense__*]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

from engine.config import ConfigError, overrides_layer
from engine.data import open_sequence
from engine.metrics.evaluate import load_trajectory_for
from engine.grid import leaderboard_grid
from engine.slam.bounds import scene_bound
from engine.slam.keyframes import KeyframeStore
from engine.slam.runtime import resolve_device, seed_everything
from engine.slam.mapper import Mapper
from engine.slam.pose import constant_velocity
from engine.slam.scene import FrameTensors, SceneModel
from engine.slam.tracker import track_frame
from leaderboard import sequence_for  # a sibling script: bench/ is on sys.path when it runs


def pose_error(c2w: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """(translation mm, rotation degrees) between two camera-to-world poses."""
    cos_angle = (np.trace(c2w[:3, :3].T @ gt[:3, :3]) - 1) / 2
    return 1000.0 * float(np.linalg.norm(c2w[:3, 3] - gt[:3, 3])), math.degrees(math.acos(np.clip(cos_angle, -1, 1)))


def probe(config, sequence, every: int) -> dict[str, np.ndarray]:
    """Errors [M, 2] (mm, degrees) of the prediction and of tracking against the young and the final map."""
    device = resolve_device(config.device)
    frames = np.arange(len(sequence) if config.max_frames is None else min(config.max_frames, len(sequence)))
    gt = sequence.gt_poses[frames]
    bound, _ = scene_bound(sequence, config.bound, frames, gt)
    seed_everything(config.seed)
    generator = torch.Generator().manual_seed(config.seed)
    scene = SceneModel.build(config, bound, device)
    mapper = Mapper(scene, config, generator)
    intrinsics = sequence.intrinsics
    store = KeyframeStore.for_image(intrinsics.height, intrinsics.width, config.mapping.keyframe_fraction, device)
    directions = torch.as_tensor(sequence.intrinsics.camera_directions(), device=device).reshape(-1, 3)
    poses = torch.as_tensor(gt, dtype=torch.float32, device=device)
    keyframes: list[int] = []
    probed: dict[int, tuple[FrameTensors, torch.Tensor, float]] = {}  # position -> frame, prediction, progress
    errors: dict[str, list] = {"prediction": [], "young": [], "final": []}

    def track_error(position: int) -> tuple[float, float]:
        frame, prediction, progress = probed[position]
        tracked = track_frame(
            scene,
            frame,
            prediction,
            config.tracking,
            torch.Generator().manual_seed(position),
            progress,
            config.divergence.max_loss,
        )
        return pose_error(tracked.c2w.double().cpu().numpy(), gt[position])

    for position, index in enumerate(frames):
        frame = FrameTensors.from_frame(sequence.frame(int(index)), directions, device)
        progress = position / max(len(frames) - 1, 1)
        if position >= 2 and position % every == 0:
            prediction = constant_velocity(poses[position - 1], poses[position - 2])
            probed[position] = (frame, prediction, progress)
            errors["prediction"].append(pose_error(prediction.double().cpu().numpy(), gt[position]))
            errors["young"].append(track_error(position))
        if position == 0:
            mapper.initialise(frame, poses[0])
        elif position % config.mapping.every == 0:
            mapper.bundle_adjust(store, poses[keyframes], frame, poses[position], False, progress)
        else:
            continue
        store.add(int(index), frame.directions, frame.rgb, frame.depth, generator)
        keyframes.append(position)
    for position in probed:
        errors["final"].append(track_error(position))
    return {name: np.array(values) for name, values in errors.items()}


def frame_to_frame_error(run_dir: Path, sequence) -> np.ndarray:
    """[N-1, 2] (mm, degrees): the error of each consecutive pair's relative motion in a run's raw trajectory."""
    c2w, frames = load_trajectory_for(sequence, run_dir / "trajectory_raw.txt")
    gt = sequence.gt_poses[frames]
    moved = [np.linalg.inv(c2w[k - 1]) @ c2w[k] for k in range(1, len(c2w))]
    true = [np.linalg.inv(gt[k - 1]) @ gt[k] for k in range(1, len(gt))]
    return np.array([pose_error(m, t) for m, t in zip(moved, true)])


def summary(errors: np.ndarray) -> str:
    t, r = errors[:, 0], errors[:, 1]
    return f"{t.mean():>8.2f} {np.median(t):>8.2f} {np.percentile(t, 90):>8.2f} {r.mean():>9.3f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, required=True, help="where the synthetic lab sequence is kept")
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument(
        "--fields", nargs="*", default=["Dense", "Sparse"], help="F labels: MLP Dense Sparse Tri. Fact."
    )
    parser.add_argument("--renderers", nargs="*", default=["SDF(direct)"], help="G labels")
    parser.add_argument("--set", dest="overrides", action="append", default=[], help="key=value over the preset")
    parser.add_argument("--every", type=int, default=1, help="probe every n-th frame")
    parser.add_argument("--runs", nargs="*", type=Path, default=[], help="SLAM run folders to compare with")
    args = parser.parse_args()
    try:
        entries = leaderboard_grid(
            "quick", overrides_layer(args.overrides), fields=args.fields, renderers=args.renderers
        )
    except ConfigError as exc:  # a bad label or --set value: the usage line and the message, no traceback
        parser.error(str(exc))

    sequence = open_sequence(sequence_for("lab", args))  # the leaderboard's cached lab sequence
    header = f"{'G':<13} {'F':<6} {'map':<11} {'mean mm':>8} {'med mm':>8} {'p90 mm':>8} {'mean deg':>9}"
    print(
        f"Tracking error on {sequence.name} ({args.frames} frames {args.width}x{args.height}), maps built from "
        f"the ground truth, preset quick {' '.join(args.overrides)}\n{header}\n{'-' * len(header)}",
        flush=True,
    )
    for entry in entries:
        start = time.perf_counter()
        errors = probe(entry.config, sequence, args.every)
        for name in ("prediction", "young", "final"):
            print(f"{entry.renderer:<13} {entry.field:<6} {name:<11} {summary(errors[name])}", flush=True)
        print(f"{'':<21}({len(errors['young'])} frames, {time.perf_counter() - start:.0f} s)", flush=True)
    if args.runs:
        print(
            f"\nFrame-to-frame error of SLAM runs (raw trajectory)\n{'run':<70} {'mean mm':>8} {'med mm':>8} "
            f"{'p90 mm':>8} {'mean deg':>9}"
        )
        for run_dir in args.runs:
            print(f"{run_dir.name:<70} {summary(frame_to_frame_error(run_dir, sequence))}")


if __name__ == "__main__":
    main()
