"""Triangle meshes: the `Mesh` every reconstruction is (extraction, culling, distance maps live beside it)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class Mesh:
    vertices: np.ndarray  # [V, 3] float, world metres
    faces: np.ndarray  # [F, 3] int
    colors: np.ndarray | None = None  # [V, 3] float in [0, 1]

    def write_ply(self, path: Path) -> None:
        import trimesh

        colors = None if self.colors is None else (np.clip(self.colors, 0, 1) * 255).astype(np.uint8)
        trimesh.Trimesh(self.vertices, self.faces, vertex_colors=colors, process=False).export(path)
