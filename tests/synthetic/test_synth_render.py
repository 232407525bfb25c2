"""Ray casting against analytic answers: z-depth in an empty box room, and colour independent of the view."""

from __future__ import annotations

import numpy as np
import trimesh

from engine.data.sequence import Intrinsics
from engine.data.synthetic.render import Renderer
from engine.data.synthetic.scene import Room
from engine.data.synthetic.texture import ProceduralTexture
from engine.data.synthetic.trajectory import look_rotation

SIZE = np.array([5.0, 4.0, 2.6])


def _box_room() -> Room:
    box = trimesh.creation.box(
        extents=SIZE, transform=trimesh.transformations.translation_matrix([0.0, 0.0, SIZE[2] / 2])
    )
    box.invert()
    return Room(parts=(box,), size=SIZE, free_half_extent=SIZE[:2] / 2)


def _pose(position, heading_deg: float, pitch_deg: float) -> np.ndarray:
    c2w = np.eye(4)
    c2w[:3, :3] = look_rotation(np.radians([heading_deg]), np.radians([pitch_deg]))[0]
    c2w[:3, 3] = position
    return c2w


def _renderer() -> Renderer:
    room = _box_room()
    return Renderer(room, ProceduralTexture.random(np.random.default_rng(0), room.n_materials))


def test_depth_is_the_z_depth_of_the_analytic_ray_box_hit():
    k = Intrinsics(width=40, height=30, fx=25.0, fy=24.0, cx=20.0, cy=15.0)
    c2w = _pose([0.3, -0.2, 1.3], heading_deg=35.0, pitch_deg=-20.0)
    _, depth = _renderer().render(c2w, k)
    v, u = np.mgrid[0:30, 0:40]
    camera = np.stack([(u - k.cx) / k.fx, -(v - k.cy) / k.fy, -np.ones_like(u, dtype=float)], axis=-1)
    world = camera @ c2w[:3, :3].T
    low, high = np.array([-2.5, -2.0, 0.0]), np.array([2.5, 2.0, 2.6])
    with np.errstate(divide="ignore", invalid="ignore"):
        exits = np.where(
            world > 0, (high - c2w[:3, 3]) / world, np.where(world < 0, (low - c2w[:3, 3]) / world, np.inf)
        )
    expected = exits.min(axis=-1)  # the ray parameter of the first wall; |z_camera| = 1 makes it the z-depth
    np.testing.assert_allclose(depth, expected, atol=1e-5)
    ray_length = expected * np.linalg.norm(camera, axis=-1)
    assert np.abs(ray_length - depth).max() > 0.3  # so the test tells z-depth from distance along the ray


def test_a_wall_point_has_the_same_colour_from_near_and_far():
    # Camera A at 2.5 m from the wall x = 2.5, camera B half way: B's pixel at an even offset (2i, 2j) from
    # the principal point sees exactly what A's pixel at offset (i, j) sees.
    renderer = _renderer()
    k = Intrinsics(width=64, height=48, fx=32.0, fy=32.0, cx=32.0, cy=24.0)
    rgb_far, depth_far = renderer.render(_pose([0.0, 0.0, 1.3], 0.0, 0.0), k)
    rgb_near, depth_near = renderer.render(_pose([1.25, 0.0, 1.3], 0.0, 0.0), k)
    v, u = np.mgrid[0:48:2, 0:64:2]
    v_far, u_far = 24 + (v - 24) // 2, 32 + (u - 32) // 2
    np.testing.assert_allclose(depth_near[v, u], 1.25, atol=1e-5)
    np.testing.assert_allclose(depth_far[v_far, u_far], 2.5, atol=1e-5)
    np.testing.assert_allclose(rgb_near[v, u], rgb_far[v_far, u_far], atol=1e-3)
    assert rgb_near[v, u].std() > 0.05  # a textured wall, not a flat colour


def test_texture_does_not_repeat_along_the_room():
    texture = ProceduralTexture.random(np.random.default_rng(4), 1)
    x = np.arange(0.0, 7.5, 0.005)
    line = np.stack([x, np.full_like(x, 0.7), np.full_like(x, 1.1)], axis=1)
    colour = texture.albedo(line, np.zeros(len(x), dtype=np.int64))
    window = int(5.0 / 0.005)
    for shift in range(10, int(2.5 / 0.005), 2):  # every shift from 5 cm to 2.5 m
        assert np.abs(colour[shift : shift + window] - colour[:window]).mean() > 0.02
    assert (colour >= 0).all() and (colour <= 1).all()
