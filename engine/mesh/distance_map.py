"""Distance maps: a triangle mesh whose every vertex carries a distance in metres, as a binary PLY.

The evaluation writes two (engine.artifacts ARTIFACTS): the reconstruction as scored with each vertex's
distance to the ground-truth surface (the Acc distance) and the ground-truth mesh as scored with each
vertex's distance to the reconstruction (the Comp distance), which the run page colours as heat maps.
The PLY is little-endian binary: `float x, y, z, distance_m` per vertex and `uchar, int` triangle lists,
which any PLY reader (three.js PLYLoader, open3d, trimesh) opens.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

DISTANCE_PROPERTY = "distance_m"
_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), (DISTANCE_PROPERTY, "<f4")])
_FACE = np.dtype([("count", "u1"), ("indices", "<i4", (3,))])
_HEADER = (
    "ply\nformat binary_little_endian 1.0\ncomment {comment}\nelement vertex {vertices}\n"
    "property float x\nproperty float y\nproperty float z\nproperty float " + DISTANCE_PROPERTY + "\n"
    "element face {faces}\nproperty list uchar int vertex_indices\nend_header\n"
)


@dataclass
class DistanceMap:
    vertices: np.ndarray  # [V, 3] float, world metres
    faces: np.ndarray  # [F, 3] int
    distances: np.ndarray  # [V] float, metres

    def write_ply(self, path: Path, comment: str = "per-vertex distance in metres") -> None:
        vertices = np.empty(len(self.vertices), _VERTEX)
        for axis, name in enumerate("xyz"):
            vertices[name] = self.vertices[:, axis]
        vertices[DISTANCE_PROPERTY] = self.distances
        faces = np.empty(len(self.faces), _FACE)
        faces["count"] = 3
        faces["indices"] = self.faces
        header = _HEADER.format(comment=comment.replace("\n", " "), vertices=len(vertices), faces=len(faces))
        with open(path, "wb") as handle:
            handle.write(header.encode("ascii"))
            handle.write(vertices.tobytes())
            handle.write(faces.tobytes())


def read_distance_map(path: Path) -> DistanceMap:
    """Read a PLY written by `DistanceMap.write_ply`; ValueError naming what is wrong with any other file."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path} is not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    counts = {words[1]: int(words[2]) for words in map(str.split, header) if words[:1] == ["element"]}
    if f"property float {DISTANCE_PROPERTY}" not in header or set(counts) != {"vertex", "face"}:
        raise ValueError(f"{path} is not a distance map (no vertex property {DISTANCE_PROPERTY})")
    body = end + len(b"end_header\n")
    vertices = np.frombuffer(data, _VERTEX, counts["vertex"], body)
    faces = np.frombuffer(data, _FACE, counts["face"], body + vertices.nbytes)
    if (faces["count"] != 3).any():
        raise ValueError(f"{path} has faces that are not triangles")
    xyz = np.stack([vertices[name] for name in "xyz"], axis=1).astype(np.float64)
    return DistanceMap(xyz, faces["indices"].astype(np.int64), vertices[DISTANCE_PROPERTY].astype(np.float64))
