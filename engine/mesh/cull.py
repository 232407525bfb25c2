"""Evaluation culling: keep only the part of a mesh that the ground-truth cameras could see.

The rule is the "Neural-RGBD/GO-Surf" strategy of neural_slam_eval (`--remove_occlusion --gt_pose`; the
paper's section 3.3 culls after Neural-RGBD; docs/protocol.md, "culling for Acc / Comp"): for every
`skip`-th camera, render the z-depth D of the uncut mesh itself; a vertex is visible in that view iff it
projects into the image (0 <= u <= W-1, 0 <= v <= H-1, z > 0) and z < D(floor(v), floor(u)) + eps (a
vertex on an empty pixel, D = 0, thus only if z < eps). A face is kept iff any of its vertices is visible
in some view; vertices no kept face uses are dropped, vertex colours are kept.

Depth comes from ray casting (open3d RaycastingScene) instead of pyrender. Ray casting hits triangles
from both sides, which is what the reference implementation gets by rendering twice with flipped
winding. Unlike pyrender there is no 10 m far plane (indoor scenes never reach it).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh

from engine.data.sequence import Intrinsics

# Faces with an edge longer than this are split before the visibility test, so culling does not depend on
# how coarsely a mesh is tessellated (docs/protocol.md). It lies above the longest edge marching cubes makes
# at the quick preset's 4 cm voxel (4 * sqrt(3) = 6.9 cm), so a reconstruction is never re-tessellated and
# its ICP (which uses mesh vertices) is unchanged.
CULL_MAX_EDGE_M = 0.08

# Upper bound on rays or vertex projections held at once (elements), to bound memory per chunk of views.
_CHUNK_ELEMENTS = 4_000_000
# open3d tensors get an explicit dtype (the array's own) and device: open3d's stubs mark both required,
# though at runtime they default to exactly these
_CPU = o3d.core.Device("CPU:0")


def cull_mesh(
    mesh: trimesh.Trimesh, c2ws: np.ndarray, intrinsics: Intrinsics, skip: int = 2, eps: float = 0.03
) -> trimesh.Trimesh:
    """Return a copy of `mesh` without the faces that none of the views c2ws[::skip] sees.

    c2ws [N,4,4] are internal OpenGL camera-to-world poses; non-finite (invalid) poses are ignored.
    Raises ValueError for a mesh without faces or when no usable pose is left.
    """
    if skip < 1:
        raise ValueError(f"cull_mesh: skip must be >= 1, got {skip}")
    if len(mesh.faces) == 0:
        raise ValueError("cull_mesh: the mesh has no faces")
    poses = np.asarray(c2ws, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"cull_mesh: expected camera poses of shape [N, 4, 4], got {poses.shape}")
    poses = poses[::skip]
    poses = poses[np.isfinite(poses).all(axis=(1, 2))]
    if len(poses) == 0:
        raise ValueError("cull_mesh: no finite camera pose to cull with")
    visible = visible_vertices(mesh, poses, intrinsics, eps)
    keep = visible[mesh.faces].any(axis=1)
    culled = mesh.copy()
    culled.update_faces(keep)
    culled.remove_unreferenced_vertices()
    return culled


def visible_vertices(mesh: trimesh.Trimesh, c2ws: np.ndarray, intrinsics: Intrinsics, eps: float) -> np.ndarray:
    """[V] bool: vertex passes the frustum and depth test (module docstring) in at least one of the views c2ws."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32), o3d.core.float32, _CPU),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32), o3d.core.uint32, _CPU),
    )
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    visible = np.zeros(len(vertices), dtype=bool)
    pixel_rays = _pixel_centre_directions(intrinsics)
    views_per_chunk = max(1, _CHUNK_ELEMENTS // max(intrinsics.width * intrinsics.height, len(vertices)))
    for start in range(0, len(c2ws), views_per_chunk):
        todo = np.flatnonzero(~visible)  # vertices already seen need no further test
        if len(todo) == 0:
            break
        poses = c2ws[start : start + views_per_chunk]
        depth = _render_depth(scene, poses, pixel_rays)
        visible[todo] = _visible_in_any(vertices[todo], poses, depth, intrinsics, eps)
    return visible


def _pixel_centre_directions(intrinsics: Intrinsics) -> np.ndarray:
    """[H*W, 3] OpenGL camera-frame rays through pixel centres (row-major), |z| = 1 so a hit distance is z-depth.

    Centres (u + 0.5, v + 0.5), as a rasteriser samples: the depth test looks up pixel floor(u), and
    this ray is the one through the middle of the interval [floor(u), floor(u) + 1) it stands for.
    """
    v, u = np.meshgrid(np.arange(intrinsics.height) + 0.5, np.arange(intrinsics.width) + 0.5, indexing="ij")
    directions = [(u - intrinsics.cx) / intrinsics.fx, -(v - intrinsics.cy) / intrinsics.fy, -np.ones_like(u)]
    return np.stack(directions, axis=-1).reshape(-1, 3)


def _stacked_transforms(transforms: np.ndarray) -> np.ndarray:
    """[K, 3, C] -> [C, K*3] so that `points [P, C] @ result` applies all K transforms in one matrix product.

    One BLAS product with 3K columns is an order of magnitude faster than a batched [K, P, 3] product.
    """
    return transforms.transpose(2, 0, 1).reshape(transforms.shape[2], -1)


def _render_depth(scene: o3d.t.geometry.RaycastingScene, c2ws: np.ndarray, pixel_rays: np.ndarray) -> np.ndarray:
    """[H*W, K] z-depth of the scene seen through each pixel of each view c2ws[k]; 0 where nothing is hit."""
    directions = (pixel_rays @ _stacked_transforms(c2ws[:, :3, :3])).reshape(len(pixel_rays), len(c2ws), 3)
    origins = np.broadcast_to(c2ws[:, :3, 3], directions.shape)
    rays = np.concatenate([origins, directions], axis=-1).astype(np.float32)
    depth = scene.cast_rays(o3d.core.Tensor(rays, o3d.core.float32, _CPU))["t_hit"].numpy()
    depth[~np.isfinite(depth)] = 0.0
    return depth


def _visible_in_any(
    vertices: np.ndarray, c2ws: np.ndarray, depth: np.ndarray, intrinsics: Intrinsics, eps: float
) -> np.ndarray:
    """[V] bool: vertex is in the frustum of, and not hidden behind depth[:, k] in, some view k."""
    homogeneous = np.concatenate([vertices, np.ones((len(vertices), 1))], axis=1)
    w2c = np.linalg.inv(c2ws)
    cam = (homogeneous @ _stacked_transforms(w2c[:, :3, :])).reshape(len(vertices), len(c2ws), 3)  # OpenGL
    x, y, z = cam[..., 0], -cam[..., 1], -cam[..., 2]  # OpenCV axes: y down, z forward
    in_front = z > 0
    z_safe = np.where(in_front, z, 1.0)
    u = intrinsics.fx * x / z_safe + intrinsics.cx
    v = intrinsics.fy * y / z_safe + intrinsics.cy
    in_frustum = in_front & (u >= 0) & (u <= intrinsics.width - 1) & (v >= 0) & (v <= intrinsics.height - 1)
    col = np.clip(np.floor(u), 0, intrinsics.width - 1).astype(np.int64)
    row = np.clip(np.floor(v), 0, intrinsics.height - 1).astype(np.int64)
    surface = depth[row * intrinsics.width + col, np.arange(len(c2ws))]
    return (in_frustum & (z < surface + eps)).any(axis=1)


def subdivided(mesh: trimesh.Trimesh, max_edge: float) -> trimesh.Trimesh:
    """The mesh with faces split until no edge is longer than `max_edge` (metres); the same mesh when none is.

    Only the geometry is kept (scoring samples the surface; colours play no part); the surface does not move.
    """
    edges = mesh.vertices[mesh.edges_unique]
    if len(edges) == 0 or np.linalg.norm(edges[:, 0] - edges[:, 1], axis=1).max() <= max_edge:
        return mesh
    vertices, faces = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge, max_iter=32)
    return trimesh.Trimesh(vertices, faces, process=False)
