import numpy as np
import pytest
import trimesh

from engine.data.sequence import Intrinsics
from engine.mesh.cull import cull_mesh

INTRINSICS = Intrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5)
LOOK_DOWN_MINUS_Z = np.eye(4)  # OpenGL camera at the origin looks along -z
LOOK_DOWN_PLUS_Z = np.diag([-1.0, 1.0, -1.0, 1.0])  # turned 180 degrees about y

RED, GREEN, BLUE, GREY = (255, 0, 0, 255), (0, 255, 0, 255), (0, 0, 255, 255), (128, 128, 128, 255)


def box(extents, centre, colour, max_edge=None) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=extents)
    if max_edge is not None:  # culling decides per vertex: a large face needs vertices inside the image
        mesh = mesh.subdivide_to_size(max_edge)
    mesh.apply_translation(centre)
    mesh.visual.vertex_colors = np.tile(colour, (len(mesh.vertices), 1))
    return mesh


def scene() -> trimesh.Trimesh:
    wall = box((3.0, 2.2, 0.05), (0, 0, -2.0), GREY, max_edge=0.1)
    in_front = box((0.3, 0.3, 0.3), (0.5, 0.3, -1.0), GREEN)
    behind_wall = box((0.4, 0.4, 0.4), (0, 0, -3.0), RED)
    behind_camera = box((0.4, 0.4, 0.4), (0, 0, 2.0), BLUE)
    return trimesh.util.concatenate([wall, in_front, behind_wall, behind_camera])


def colours(mesh: trimesh.Trimesh) -> set[tuple[int, ...]]:
    return {tuple(int(c) for c in row) for row in np.unique(mesh.visual.vertex_colors, axis=0)}


def test_culling_removes_what_no_camera_sees_and_keeps_the_rest():
    mesh = scene()
    culled = cull_mesh(mesh, np.stack([LOOK_DOWN_MINUS_Z]), INTRINSICS, skip=1)
    # the occluded box and the box behind the camera are gone; the wall and the box in front stay
    assert colours(culled) == {GREY, GREEN}
    assert culled.bounds[0][2] > -2.1 and culled.bounds[1][2] < -0.8
    # the front box's back face is hidden by its own front face: only the faces touching a visible vertex stay
    green_faces = (culled.visual.vertex_colors[culled.faces][:, 0] == GREEN).all(axis=1)
    assert 0 < green_faces.sum() < 12
    # unreferenced vertices are dropped, vertices are not moved
    assert len(np.unique(culled.faces)) == len(culled.vertices)
    assert np.isin(culled.vertices.view("f8,f8,f8"), mesh.vertices.view("f8,f8,f8")).all()


def test_every_skip_th_view_is_used_and_invalid_poses_are_ignored():
    mesh = scene()
    poses = np.stack([LOOK_DOWN_MINUS_Z, LOOK_DOWN_PLUS_Z])
    assert BLUE in colours(cull_mesh(mesh, poses, INTRINSICS, skip=1))
    assert BLUE not in colours(cull_mesh(mesh, poses, INTRINSICS, skip=2))  # only view 0
    with_nan = np.stack([np.full((4, 4), np.nan), LOOK_DOWN_PLUS_Z])
    assert colours(cull_mesh(mesh, with_nan, INTRINSICS, skip=1)) == {BLUE}


def test_depth_tolerance_keeps_geometry_just_behind_a_surface():
    # a small plate 2 cm behind the front face of a large one: inside the 3 cm tolerance, outside a 1 cm one
    front = box((1.0, 1.0, 0.01), (0, 0, -1.0), GREY, max_edge=0.1)
    plate = box((0.1, 0.1, 0.001), (0, 0, -1.015), RED)
    mesh = trimesh.util.concatenate([front, plate])
    assert RED in colours(cull_mesh(mesh, LOOK_DOWN_MINUS_Z[None], INTRINSICS, skip=1, eps=0.03))
    assert RED not in colours(cull_mesh(mesh, LOOK_DOWN_MINUS_Z[None], INTRINSICS, skip=1, eps=0.01))


def test_culling_rejects_meshes_without_faces_and_missing_poses():
    with pytest.raises(ValueError, match="no faces"):
        cull_mesh(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), dtype=int)), np.eye(4)[None], INTRINSICS)
    with pytest.raises(ValueError, match="no finite camera pose"):
        cull_mesh(scene(), np.full((2, 4, 4), np.nan), INTRINSICS)
    with pytest.raises(ValueError, match=r"\[N, 4, 4\]"):
        cull_mesh(scene(), np.eye(4), INTRINSICS)
