"""Display copies of large meshes: quadric decimation, cached beside the artifact.

A Replica room reconstructed at 2 cm has about a million triangles (tens of MB); the browser viewer
gets at most `MAX_PREVIEW_TRIANGLES`, which keeps the download small and the viewer interactive.
Artifacts are immutable, so a cached preview stays valid for as long as it is newer than its source.
A distance map (engine.mesh.distance_map) keeps its per-vertex distances: each vertex of the decimated copy
takes the distance of the nearest vertex of the full mesh (decimation moves vertices, it invents no surface).
"""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from engine.mesh.distance_map import DISTANCE_PROPERTY, DistanceMap, read_distance_map
from engine.mesh import Mesh

MAX_PREVIEW_TRIANGLES = 200_000
_FACE_COUNT = re.compile(rb"^element face (\d+)\s*$", re.MULTILINE)


def ply_face_count(path: Path) -> int:
    """The triangle (face) count declared in a PLY header, read without loading the mesh."""
    with open(path, "rb") as handle:
        head = handle.read(65536)
    if not head.startswith(b"ply"):
        raise ValueError(f"{path} is not a PLY file (no 'ply' magic at its start)")
    header = head.split(b"end_header", 1)[0]
    match = _FACE_COUNT.search(header)
    return int(match.group(1)) if match else 0


def is_distance_map(path: Path) -> bool:
    """Whether a PLY's vertices carry engine.mesh.distance_map's distance property."""
    with open(path, "rb") as handle:
        header = handle.read(65536).split(b"end_header", 1)[0]
    return f"property float {DISTANCE_PROPERTY}".encode() in header


def preview_path(mesh_path: Path) -> Path:
    """Where the decimated copy of `mesh_path` is cached."""
    return mesh_path.with_name(f"{mesh_path.stem}.preview.ply")


def mesh_for_display(mesh_path: Path, max_triangles: int = MAX_PREVIEW_TRIANGLES) -> Path:
    """The PLY to send to the viewer: the mesh itself when small enough, else its cached decimated copy.

    The first call for a large mesh decimates it (open3d quadric decimation keeps the vertex colours) and
    writes the copy atomically, so concurrent requests never see a half-written preview.
    """
    mesh_path = Path(mesh_path)
    if ply_face_count(mesh_path) <= max_triangles:
        return mesh_path
    cached = preview_path(mesh_path)
    if cached.exists() and cached.stat().st_mtime >= mesh_path.stat().st_mtime:
        return cached
    import open3d as o3d  # heavy; only the first request for a large mesh needs it

    mesh: Mesh | DistanceMap
    if is_distance_map(mesh_path):
        full = read_distance_map(mesh_path)
        source = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(full.vertices), o3d.utility.Vector3iVector(full.faces.astype(np.int32))
        )
        reduced = source.simplify_quadric_decimation(target_number_of_triangles=max_triangles)
        vertices = np.asarray(reduced.vertices)
        nearest = cKDTree(full.vertices).query(vertices)[1]
        mesh = DistanceMap(vertices, np.asarray(reduced.triangles), full.distances[nearest])
    else:
        source = o3d.io.read_triangle_mesh(mesh_path)
        reduced = source.simplify_quadric_decimation(target_number_of_triangles=max_triangles)
        colors = np.asarray(reduced.vertex_colors) if reduced.has_vertex_colors() else None
        mesh = Mesh(np.asarray(reduced.vertices), np.asarray(reduced.triangles), colors)
    handle, tmp_name = tempfile.mkstemp(dir=cached.parent, prefix=f".{cached.stem}.", suffix=".ply")
    os.close(handle)
    try:
        mesh.write_ply(Path(tmp_name))
        os.replace(tmp_name, cached)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return cached
