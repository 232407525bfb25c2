"""Small synthetic sequences shared by the tests (generated once per session, 64x48)."""

from __future__ import annotations

import numpy as np
import pytest

from engine.data.sequence import Intrinsics
from engine.data.synthetic import generate_scene, synthesize

SIZE = (64, 48)
FRAMES = 12
SEED = 3


@pytest.fixture(scope="session")
def lab_replica(tmp_path_factory):
    """(scene folder written in the Replica layout, the same sequence in memory)."""
    root = tmp_path_factory.mktemp("lab_replica")
    path = generate_scene(root, "lab", FRAMES, *SIZE, seed=SEED, fmt="replica", progress=False)
    return path, synthesize("lab", FRAMES, *SIZE, seed=SEED, fmt="replica")


@pytest.fixture(scope="session")
def practical_neuralrgbd(tmp_path_factory):
    """(scene folder written in the NeuralRGBD layout, the same sequence in memory)."""
    out = tmp_path_factory.mktemp("practical") / "scene"
    path = generate_scene(out, "practical", FRAMES, *SIZE, seed=SEED, fmt="neuralrgbd", progress=False)
    return path, synthesize("practical", FRAMES, *SIZE, seed=SEED, fmt="neuralrgbd")


def back_project(depth: np.ndarray, c2w: np.ndarray, k: Intrinsics) -> np.ndarray:
    """World points [M, 3] of the pixels with depth > 0, written out from the pinhole model: OpenGL camera
    x right, y up, looking along -z; pixel (u, v) at z-depth d is (d (u - cx)/fx, -d (v - cy)/fy, -d)."""
    v, u = np.nonzero(depth > 0)
    d = depth[v, u].astype(np.float64)
    camera = np.stack([d * (u - k.cx) / k.fx, -d * (v - k.cy) / k.fy, -d], axis=1)
    return camera @ c2w[:3, :3].T + c2w[:3, 3]


def mesh_distance(mesh_path, points: np.ndarray) -> np.ndarray:
    """Unsigned distance of points to the mesh stored in a PLY file."""
    import open3d as o3d
    import trimesh

    mesh = trimesh.load(mesh_path, process=False)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    return scene.compute_distance(o3d.core.Tensor(points.astype(np.float32))).numpy()
