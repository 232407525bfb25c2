"""The procedural room and the camera paths: layout guarantees, smoothness, loop closure, clearance."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from engine.data.synthetic.render import Renderer
from engine.data.synthetic.scene import LOW_TOP, build_room
from engine.data.synthetic.texture import ProceduralTexture
from engine.data.synthetic.trajectory import CLEARANCE, lab_trajectory, practical_trajectory

SEEDS = range(4)


def _steps(c2ws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame translation (m) and rotation angle (deg) between consecutive poses."""
    translation = np.linalg.norm(np.diff(c2ws[:, :3, 3], axis=0), axis=1)
    relative = np.einsum("nji,njk->nik", c2ws[:-1, :3, :3], c2ws[1:, :3, :3])
    cos = (np.trace(relative, axis1=1, axis2=2) - 1) / 2
    return translation, np.degrees(np.arccos(np.clip(cos, -1, 1)))


def _room_and_paths(seed: int, frames: int = 100):
    rng = np.random.default_rng(seed)
    room = build_room(rng)
    return room, lab_trajectory(room, frames, rng), practical_trajectory(room, frames, rng)


def test_room_is_deterministic_per_seed_and_varies_between_seeds():
    a, b, c = (
        build_room(np.random.default_rng(1)),
        build_room(np.random.default_rng(1)),
        build_room(np.random.default_rng(2)),
    )
    np.testing.assert_array_equal(a.triangles()[0], b.triangles()[0])
    assert not np.array_equal(a.size, c.size)


@pytest.mark.parametrize("seed", SEEDS)
def test_room_layout_keeps_the_centre_free_and_has_thin_structures(seed):
    room = build_room(np.random.default_rng(seed))
    assert 4.6 <= room.size[0] <= 5.4 and 3.7 <= room.size[1] <= 4.3 and 2.5 <= room.size[2] <= 2.8
    vertices, faces, material = room.triangles()
    assert (np.abs(vertices[:, :2]) <= room.size[:2] / 2 + 1e-9).all()
    assert vertices[:, 2].min() >= -1e-9 and vertices[:, 2].max() <= room.size[2] + 1e-9
    assert all(part.is_watertight for part in room.parts[6:])  # every piece of furniture is closed
    furniture = trimesh.util.concatenate(list(room.parts[6:]))
    points = furniture.sample(50_000, seed=seed)
    inside_free = (np.abs(points[:, :2]) < room.free_half_extent).all(axis=1)
    assert inside_free.any() and points[inside_free, 2].max() <= LOW_TOP + 1e-9
    # thin structures: upright parts 2-4 cm across (table and chair legs, poles, the coat rack)
    extents = np.array([p.extents for p in room.parts[6:]])
    thin = (extents[:, :2].min(axis=1) <= 0.04) & (extents[:, 2] >= 0.3)
    assert thin.sum() >= 10
    assert len(room.parts) > 40 and material.max() == room.n_materials - 1


def test_subdivided_mesh_is_the_same_surface_with_short_edges():
    room = build_room(np.random.default_rng(0))
    vertices, faces, _ = room.triangles()
    fine_vertices, fine_faces, vertex_material = room.subdivided(0.2)
    coarse, fine = (
        trimesh.Trimesh(vertices, faces, process=False),
        trimesh.Trimesh(fine_vertices, fine_faces, process=False),
    )
    assert fine.area == pytest.approx(coarse.area, rel=1e-9)
    assert fine.edges_unique_length.max() <= 0.2
    assert len(vertex_material) == len(fine_vertices)


@pytest.mark.parametrize("seed", SEEDS)
def test_paths_keep_their_distance_from_every_surface(seed):
    room, lab, practical = _room_and_paths(seed)
    renderer = Renderer(room, ProceduralTexture.random(np.random.default_rng(0), room.n_materials))
    for c2ws in (lab, practical):
        assert renderer.distance(c2ws[:, :3, 3]).min() >= CLEARANCE
        rotations = c2ws[:, :3, :3]
        np.testing.assert_allclose(
            rotations @ rotations.transpose(0, 2, 1), np.tile(np.eye(3), (100, 1, 1)), atol=1e-12
        )
        np.testing.assert_allclose(np.linalg.det(rotations), 1.0)
        np.testing.assert_allclose(rotations[:, 2, 0], 0.0, atol=1e-12)  # no roll: the right axis is horizontal


@pytest.mark.parametrize("seed", SEEDS)
def test_lab_loop_is_smooth_and_closes(seed):
    room, lab, _ = _room_and_paths(seed)
    translation, rotation = _steps(lab)
    # one turn around the room in 100 frames: 3.6 deg per frame at constant speed; the eased start and end
    # (15 % of the loop each) raise the cruising speed by 1 / (1 - 0.15)
    assert translation.max() < 0.04 and rotation.max() < 6.0
    cruise = slice(20, 80)
    assert translation[cruise].min() > 0.01 and rotation[cruise].min() > 2.5
    # starts from rest, so frame 1 is where constant velocity (zero at frame 1) puts it
    assert translation[0] < 0.1 * np.median(translation) and rotation[0] < 0.1 * np.median(rotation)
    # smooth: the constant-velocity prediction of each position is off by less than 5 mm (the most while
    # the speed ramps up or down)
    assert np.linalg.norm(np.diff(lab[:, :3, 3], n=2, axis=0), axis=1).max() < 0.005
    # closed: it comes back to rest at the start
    closing_t, closing_r = _steps(np.stack([lab[-1], lab[0]]))
    assert closing_t[0] < 0.1 * np.median(translation) and closing_r[0] < 0.1 * np.median(rotation)


def test_lab_loop_is_the_same_closed_curve_whatever_the_frame_count():
    rng = np.random.default_rng(0)
    room = build_room(rng)
    state = rng.bit_generator.state
    sparse = lab_trajectory(room, 100, rng)
    rng.bit_generator.state = state
    dense = lab_trajectory(room, 200, rng)
    np.testing.assert_allclose(dense[::2], sparse, atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_lab_loop_covers_every_direction(seed):
    _, lab, _ = _room_and_paths(seed)
    forward = -lab[:, :3, 2]
    heading = np.degrees(np.arctan2(forward[:, 1], forward[:, 0]))
    assert np.histogram(heading, bins=8, range=(-180, 180))[0].min() > 0


@pytest.mark.parametrize("seed", SEEDS)
def test_practical_sweep_is_smooth_partial_and_loop_free(seed):
    _, _, practical = _room_and_paths(seed)
    translation, rotation = _steps(practical)
    assert translation.max() < 0.02 and rotation.max() < 2.0
    positions = practical[:, :3, 3]
    assert np.linalg.norm(positions[-1] - positions[0]) > 0.8
    # loop-free: ever farther from the start, and the view turns one way only
    assert (np.diff(np.linalg.norm(positions - positions[0], axis=1)) > 0).all()
    forward = -practical[:, :3, 2]
    heading = np.unwrap(np.arctan2(forward[:, 1], forward[:, 0]))
    turning = np.diff(heading)
    assert (turning > 0).all() or (turning < 0).all()
    assert 95 <= np.degrees(np.ptp(heading)) <= 145  # part of the room, not all of it
