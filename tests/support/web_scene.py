"""The web tests' world: a migrated database seeded through the service's models, artifacts on disk, the app
served by uvicorn on 127.0.0.1 (random port, in a thread) and one headless Chromium.

Seeded runs (metric values from the paper's Table 3, constant offsets per sequence that cancel in the mean,
so every board number is known by hand):

  lab:  C MLP/SDF(direct)  A Dense/SDF(direct)  B Sparse/SDF(direct)  D Dense/SDF(density)  E Tri./SDF(density)
        X external results (worst in every column)
        U Dense/SDF(direct) on 12 frames (unofficial: the best numbers, never ranked), K Dense on the quick track
        plus Q queued, R running (room0 at frame 10 of 20), J partial (B's numbers, office4 failed with an error and a log:
        on the board after the complete runs, its cells saying fail)
  practical: P1..P4 on the Targets/Indicators layout (marks up to the third place)

Run A has artifacts on room0: a coloured mesh, its trajectory (the ground truth moved by a rigid transform
with +-1 cm alternating height errors, so ATE is exactly 1 cm), curves.json and the two distance maps of
`scored_sphere` (the mesh against a ground truth 6 cm aside with a box under it). Run B has a mesh on room0
(`coloured_box`) for the compare page's side-by-side viewers. The ground truth itself is a
tiny Replica-layout room0 (a circle of 20 poses) registered as the "replica" dataset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from engine.data.sequence import Intrinsics
from engine.data.writers import write_replica
from engine.metrics.evaluate import ReconstructionScore
from engine.mesh import Mesh
from server.scenarios import load_manifest


def _lab_columns():
    spec = load_manifest().get("lab")
    assert spec is not None, "the shipped manifest has a lab scenario"
    return spec.columns


GT_FRAMES = 20
CIRCLE_RADIUS_M = 1.0
HEIGHT_ERROR_M = 0.01

# the lab board's columns, in its order (server/scenarios.json's lab layout)
LAB_KEYS = [column.metric.key for column in _lab_columns()]
# name -> (field type, structure, renderer type, lab metrics in LAB_KEYS order); no field type: external results
LAB_RUNS = {
    "C": ("mlp", "coupled", "sdf_direct", [11.95, 8.36, 76.82, 14.41, 24.20, 3.12, 293, 421]),
    "A": ("dense", "coupled_base", "sdf_direct", [1.65, 5.62, 83.93, 1.37, 27.88, 1.50, 288, 286]),
    "B": ("hash", "decoupled", "sdf_direct", [1.76, 5.66, 83.61, 1.40, 28.23, 1.65, 197, 300]),
    "D": ("dense", "coupled_base", "sdf_density", [1.60, 5.58, 84.01, 1.31, 27.77, 4.42, 253, 585]),
    "E": ("triplane", "decoupled", "sdf_density", [1.80, 5.59, 83.82, 1.49, 27.55, 4.51, 376, 829]),
    "X": (None, None, None, [20.0, 15.0, 60.0, 30.0, 20.0, 9.0, 500, 900]),  # external, last in every column
}
PRACTICAL_KEYS = ["acc_cm", "comp_cm", "comp_ratio", "ate_cm", "procedural_psnr", "procedural_depth_l1_cm"]
PRACTICAL_RUNS = {  # Table 4, SDF(direct)
    "P1": ("dense", "coupled_base", "sdf_direct", [2.69, 4.69, 83.45, 1.96, 25.15, 1.70]),
    "P2": ("hash", "decoupled", "sdf_direct", [2.84, 4.81, 82.64, 2.12, 25.23, 1.84]),
    "P3": ("triplane", "decoupled", "sdf_direct", [2.29, 4.42, 84.01, 1.89, 24.67, 1.85]),
    "P4": ("factorisation", "decoupled", "sdf_direct", [2.62, 4.47, 83.54, 1.94, 24.69, 1.87]),
}
# U: better than every lab run in every column, on 12 frames per sequence (max_frames, a protocol key): shown
# in the unofficial block, never ranked or marked. K: the quick preset's Dense, ranked on the quick track only.
UNOFFICIAL_RUN = ("dense", "coupled_base", "sdf_direct", [0.5, 1.0, 99.0, 0.15, 40.0, 0.5, 10, 10])
QUICK_RUN = ("dense", "coupled_base", "sdf_direct", [2.5, 6.0, 80.0, 2.04, 25.0, 2.0, 150, 200])
FAILED_SEQUENCE = "office4"
FAILED_ERROR = "diverged: tracking loss became NaN at frame 12 (divergence.max_loss); lower tracking.lr_trans"
FAILED_LOG = "frame 11 loss 0.412\nframe 12 loss nan\nstopping: divergence"


def sequence_offsets(n: int) -> np.ndarray:
    """Per-sequence offsets that sum to zero, so each mean over the sequences is the run's base value."""
    offsets = 0.1 * np.arange(n)
    return offsets - offsets.mean()


def circle_poses(frames: int = GT_FRAMES) -> np.ndarray:
    """OpenGL c2w on a circle of radius 1 m in the z = 1.2 m plane (Replica's world is z up)."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    angles = 2 * np.pi * np.arange(frames) / frames
    poses[:, 0, 3] = CIRCLE_RADIUS_M * np.cos(angles)
    poses[:, 1, 3] = CIRCLE_RADIUS_M * np.sin(angles)
    poses[:, 2, 3] = 1.2
    return poses


def estimated_poses(gt: np.ndarray) -> np.ndarray:
    """Ground truth with +-1 cm alternating height errors, then rotated 30 degrees about z and shifted.

    On an even number of evenly spaced circle points the alternating errors are uncorrelated with x and y,
    so the best rigid alignment is exactly the inverse transform and every frame's error is 1 cm.
    """
    est = gt.copy()
    est[:, 2, 3] += HEIGHT_ERROR_M * (-1.0) ** np.arange(len(gt))
    angle = np.radians(30)
    moved = np.eye(4)
    moved[:2, :2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    moved[:3, 3] = [0.5, -0.2, 0.1]
    return moved @ est


def write_ground_truth(root: Path) -> Path:
    """A Replica-layout room0 of GT_FRAMES tiny frames on the circle."""
    intrinsics = Intrinsics(width=8, height=6, fx=6.0, fy=6.0, cx=4.0, cy=3.0)
    rgbs = [np.full((6, 8, 3), 0.5, np.float32)] * GT_FRAMES
    depths = [np.full((6, 8), 1.5, np.float32)] * GT_FRAMES
    return write_replica(root, "room0", rgbs, depths, circle_poses(), intrinsics)


def coloured_mesh() -> Mesh:
    """An icosphere coloured by position: clearly not the viewer's background anywhere."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    return Mesh(sphere.vertices, sphere.faces, 0.15 + 0.7 * (sphere.vertices + 0.5))


def coloured_box() -> Mesh:
    """Run B's mesh on room0 for the compare page: a 0.8 m cube coloured by position."""
    box = trimesh.creation.box(extents=(0.8, 0.8, 0.8)).subdivide_to_size(0.1)
    return Mesh(box.vertices, box.faces, 0.2 + 0.6 * (box.vertices + 0.4) / 0.8)


GT_SHIFT_M = 0.06  # the seeded ground-truth sphere lies this far along x from the reconstruction


def scored_sphere() -> ReconstructionScore:
    """The coloured mesh scored against a ground truth of the same sphere moved GT_SHIFT_M along x plus a
    box 30 cm under it that the reconstruction lacks: Acc distances from 0 to 6 cm, Comp up to about 0.5 m."""
    reconstruction = coloured_mesh()
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    sphere.apply_translation((GT_SHIFT_M, 0.0, 0.0))
    box = trimesh.creation.box(extents=(0.8, 0.8, 0.2)).subdivide_to_size(0.1)
    box.apply_translation((0.0, 0.0, -0.9))
    ground_truth = trimesh.util.concatenate([sphere, box])
    scored = trimesh.Trimesh(reconstruction.vertices, reconstruction.faces, process=False)
    return ReconstructionScore({}, scored=scored, ground_truth=ground_truth)
