"""The synthetic tests' generator settings and the geometry they check with: back-projection of a depth map and
the distance of points to a stored mesh."""

from __future__ import annotations

import numpy as np

from engine.data.sequence import Intrinsics

SIZE = (64, 48)
FRAMES = 12
SEED = 3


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
