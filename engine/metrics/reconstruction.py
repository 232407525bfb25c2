"""3D reconstruction metrics: accuracy, completion, completion ratio, precision, recall, F-score.

The protocol of neural_slam_eval / NICE-SLAM `eval_recon.py` (the paper's Evaluation Metrics, section 3.3):
optional point-to-point ICP of the reconstruction's vertices onto the ground truth's (0.1 m, identity
start), then `n_samples` area-uniform surface samples on each mesh, then nearest-neighbour distances:

* Acc (cm)  = mean over reconstruction samples of the distance to the ground truth,
* Comp (cm) = mean over ground-truth samples of the distance to the reconstruction,
* Comp% = share of ground-truth samples closer than 5 cm (strict <),
* precision / recall = share of reconstruction / ground-truth samples closer than `threshold` (strict <),
  F-score their harmonic mean (all in percent; the reference implementation has no F-score).

`mode="points"` measures to the nearest *sample* of the other mesh (the reference implementation; published
numbers use it). Its "sampling floor" is about 1 cm at room scale even for a perfect mesh. `mode="surface"`
measures the exact distance to the other mesh's triangles, which has no floor.
Samples are seeded, so a result is reproducible (the reference implementation does not seed).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import open3d as o3d
import trimesh
from scipy.spatial import cKDTree

COMP_RATIO_THRESHOLD_M = 0.05  # fixed by the paper's Comp% (< 5 cm, section 3.3), independent of `threshold`

DistanceMode = Literal["points", "surface"]
# open3d tensors get an explicit dtype (the array's own) and device: open3d's stubs mark both required,
# though at runtime they default to exactly these
_CPU = o3d.core.Device("CPU:0")


def evaluate_reconstruction(
    pred: trimesh.Trimesh,
    gt: trimesh.Trimesh,
    *,
    n_samples: int = 200_000,
    seed: int = 0,
    icp: bool = True,
    icp_threshold: float = 0.1,
    mode: DistanceMode = "points",
    threshold: float = 0.05,
) -> dict[str, float]:
    """Score `pred` against `gt` -> {acc_cm, comp_cm, comp_ratio, precision, recall, fscore}.

    With `icp`, pred is first moved by `icp_align(pred, gt, icp_threshold)` (the inputs are not modified).
    Raises ValueError for an empty or degenerate mesh, an unknown mode or a non-positive sample count.
    """
    if mode not in ("points", "surface"):
        raise ValueError(f"unknown distance mode {mode!r}; use 'points' or 'surface'")
    if n_samples < 1:
        raise ValueError(f"n_samples must be positive, got {n_samples}")
    _check_mesh(pred, "reconstructed")
    _check_mesh(gt, "ground-truth")
    if icp:
        pred = pred.copy()
        pred.apply_transform(icp_align(pred, gt, icp_threshold))
    # two independent streams: the same seed for both meshes would put a mesh's samples on top of
    # another copy's and hide the sampling floor of mode "points"
    pred_seed, gt_seed = np.random.SeedSequence(seed).spawn(2)
    pred_points = _sample(pred, n_samples, pred_seed)
    gt_points = _sample(gt, n_samples, gt_seed)
    if mode == "points":
        to_gt = cKDTree(gt_points).query(pred_points, workers=-1)[0]
        to_pred = cKDTree(pred_points).query(gt_points, workers=-1)[0]
    else:
        to_gt = surface_distance(gt, pred_points)
        to_pred = surface_distance(pred, gt_points)
    precision = 100.0 * float(np.mean(to_gt < threshold))
    recall = 100.0 * float(np.mean(to_pred < threshold))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return {
        "acc_cm": 100.0 * float(to_gt.mean()),
        "comp_cm": 100.0 * float(to_pred.mean()),
        "comp_ratio": 100.0 * float(np.mean(to_pred < COMP_RATIO_THRESHOLD_M)),
        "precision": precision,
        "recall": recall,
        "fscore": fscore,
    }


def icp_align(pred: trimesh.Trimesh, gt: trimesh.Trimesh, threshold: float = 0.1) -> np.ndarray:
    """[4,4] point-to-point ICP transform of pred's vertices onto gt's (identity start, open3d defaults)."""
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pred.vertices, dtype=np.float64)))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(gt.vertices, dtype=np.float64)))
    result = o3d.pipelines.registration.registration_icp(
        source, target, threshold, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint()
    )
    return np.asarray(result.transformation).copy()


def _check_mesh(mesh: trimesh.Trimesh, role: str) -> None:
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"the {role} mesh must be a triangle mesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise ValueError(f"the {role} mesh has no faces; nothing to evaluate")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"the {role} mesh has non-finite vertex coordinates")
    if not mesh.area > 0:
        raise ValueError(f"the {role} mesh has zero surface area (all faces degenerate)")


def _sample(mesh: trimesh.Trimesh, count: int, seed: np.random.SeedSequence) -> np.ndarray:
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=np.random.default_rng(seed))
    return np.asarray(points, dtype=np.float64)


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """[P] exact unsigned distance from each point to the mesh's triangles."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32), o3d.core.float32, _CPU),
        o3d.core.Tensor(np.asarray(mesh.faces, dtype=np.uint32), o3d.core.uint32, _CPU),
    )
    distance = scene.compute_distance(o3d.core.Tensor(points.astype(np.float32), o3d.core.float32, _CPU))
    return distance.numpy().astype(np.float64)
