"""A room of walls and a table seen by a camera turning once around it: a posed sequence with black frames and
its ground-truth mesh, for the tests of evaluation and distance maps (evaluation never reads the images)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from engine.data.sequence import Frame, Intrinsics, Sequence

INTRINSICS = Intrinsics(width=32, height=24, fx=20.0, fy=20.0, cx=15.5, cy=11.5)


@dataclass
class PosedSequence(Sequence):
    """Ground-truth poses and a GT mesh path; black frames (evaluation never reads the images)."""

    def frame(self, i: int) -> Frame:
        h, w = self.intrinsics.height, self.intrinsics.width
        return Frame(i, np.zeros((h, w, 3), np.float32), np.zeros((h, w), np.float32), self.pose_or_none(i))


def room_mesh() -> trimesh.Trimesh:
    walls = trimesh.creation.box(extents=(4.0, 2.5, 3.0)).subdivide_to_size(0.2)
    table = trimesh.creation.box(extents=(1.0, 0.8, 0.6)).subdivide_to_size(0.2)
    table.apply_translation((0.8, -0.85, -0.6))
    return trimesh.util.concatenate([walls, table])


def camera_loop(n: int) -> np.ndarray:
    """OpenGL c2w of a camera turning once around the room's vertical (y) axis, 30 cm off centre."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    poses[:, :3, :3] = Rotation.from_euler("y", angles[:, None]).as_matrix()
    poses[:, :3, 3] = np.stack([0.3 * np.cos(angles), np.zeros(n), 0.3 * np.sin(angles)], axis=1)
    return poses


def make_sequence(tmp_path: Path, n: int = 16) -> PosedSequence:
    gt_path = tmp_path / "gt_mesh.ply"
    room_mesh().export(gt_path)
    return PosedSequence(
        name="room", format="test", root=tmp_path, intrinsics=INTRINSICS, gt_poses=camera_loop(n), gt_mesh_path=gt_path
    )
