"""The one place that scores a run (a trajectory and/or a mesh) against a sequence's ground truth.

`score` is the one entry point: engine.pipeline (`nerfslam run`, the service's worker), `nerfslam eval` (through
`evaluate_run`, which raises where `score` notes), the studies and the benches call it, for engine runs and for
results uploaded from other systems alike, so every number on the leaderboard comes from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import trimesh

from engine.data.sequence import Sequence
from engine.mesh.cull import CULL_MAX_EDGE_M, cull_mesh, subdivided
from engine.metrics.catalog import DEFAULT_EVAL_SAMPLES, METRICS, Alignment
from engine.mesh.distance_map import DistanceMap
from engine.metrics.reconstruction import DistanceMode, evaluate_reconstruction, icp_align, surface_distance
from engine.metrics.trajectory import (
    AteResult,
    ate,
    ate_rotation_deg,
    match_frames,
    read_trajectory,
    rpe,
)

EvalProtocol = Literal["paper", "symmetric"]
PROTOCOLS: dict[str, str] = {
    "paper": "the reconstruction culled (ground-truth poses of every 2nd frame, frustum + occlusion) and scored "
    "against the ground-truth mesh as released (uncut Replica, virtual-camera-culled NeuralRGBD)",
    "symmetric": "the reconstruction and the ground-truth mesh culled with the same views and rule",
}


def evaluate_run(
    sequence: Sequence,
    trajectory_c2w: np.ndarray | None,
    frame_indices: np.ndarray | None,
    mesh: trimesh.Trimesh | Path | None,
    *,
    protocol: EvalProtocol = "paper",
    gt_mesh: Path | None = None,
    cull: bool = True,
    icp: bool = True,
    mode: DistanceMode = "points",
    n_samples: int = DEFAULT_EVAL_SAMPLES,
    seed: int = 0,
) -> dict[str, float]:
    """Metrics of a run on `sequence`: ATE (if a trajectory is given) and reconstruction (if a mesh is given).

    trajectory_c2w [N,4,4] internal OpenGL c2w of the frames `frame_indices` [N] (None: frames 0..N-1);
    ATE after rigid alignment without scale, frames with invalid ground truth dropped. Keys: ate_cm,
    ate_mean_cm, ate_median_cm, ate_max_cm, acc_cm, comp_cm, comp_ratio, precision, recall, fscore (only
    those whose inputs were given).

    The reconstruction is scored by `protocol` (PROTOCOLS, docs/protocol.md): the reconstruction is culled
    against the ground-truth poses of the evaluated frames (those of the trajectory when one is given, else
    every frame), every second one, frustum plus a 3 cm occlusion test (engine.mesh.cull); `paper` scores
    it against the ground-truth mesh as the dataset releases it for evaluation (`sequence.paper_gt_mesh_path`:
    uncut for Replica, the virtual-camera-culled `gt_mesh_cull_virt_cams.ply` for NeuralRGBD), as the
    paper's numbers were made; `symmetric` culls the ground truth (`sequence.gt_mesh_path`) with the same
    views and rule, for sequences that see only part of a room. `gt_mesh` names another ground truth;
    `cull=False` compares the meshes as given.
    Raises ValueError (DatasetError for the sequence) naming the problem for any bad input.
    """
    scores = score(
        sequence,
        trajectory_c2w,
        frame_indices,
        mesh,
        protocol=protocol,
        gt_mesh=gt_mesh,
        cull=cull,
        icp=icp,
        mode=mode,
        n_samples=n_samples,
        seed=seed,
        strict=True,
    )
    return scores.metrics


@dataclass
class Scores:
    metrics: dict[str, float]
    notes: list[str]  # one line per part that could not be scored, naming why
    trajectory: TrajectoryScore | None
    reconstruction: ReconstructionScore | None


def score(
    sequence: Sequence,
    trajectory: np.ndarray | None,
    frame_indices: np.ndarray | None,
    mesh: trimesh.Trimesh | Path | None,
    *,
    raw_trajectory: np.ndarray | None = None,
    protocol: EvalProtocol = "paper",
    gt_mesh: Path | None = None,
    cull: bool = True,
    icp: bool = True,
    mode: DistanceMode = "points",
    n_samples: int = DEFAULT_EVAL_SAMPLES,
    seed: int = 0,
    strict: bool = False,
) -> Scores:
    """The one scoring of a run on a sequence: the trajectory (ATE, RPE; `raw_trajectory` adds ate_raw_cm) and
    the reconstruction (Acc / Comp, ...) scored separately, so one that cannot be scored leaves the other's
    numbers. Each part that cannot be scored becomes a note naming why (`strict`: raises its ValueError).
    Culling uses the ground-truth poses of the trajectory's frames (see evaluate_run for the options)."""
    metrics: dict[str, float] = {}
    notes: list[str] = []
    scored: TrajectoryScore | None = None
    reconstruction: ReconstructionScore | None = None
    if trajectory is not None:
        try:
            scored = score_trajectory(sequence, trajectory, frame_indices)
            metrics.update(scored.metrics)
            if raw_trajectory is not None:
                metrics["ate_raw_cm"] = score_trajectory(sequence, raw_trajectory, frame_indices).metrics["ate_cm"]
        except ValueError as exc:
            if strict:
                raise
            notes.append(f"no trajectory metrics: {exc}")
    if mesh is None:
        notes.append("no reconstruction metrics: the run produced no surface")
    else:
        try:
            reconstruction = score_reconstruction(
                sequence,
                mesh,
                scored.frames if scored is not None else frame_indices,
                protocol=protocol,
                gt_mesh=gt_mesh,
                cull=cull,
                icp=icp,
                mode=mode,
                n_samples=n_samples,
                seed=seed,
            )
            metrics.update(reconstruction.metrics)
        except ValueError as exc:
            if strict:
                raise
            notes.append(f"no reconstruction metrics: {exc}")
    return Scores(metrics, notes, scored, reconstruction)


@dataclass
class TrajectoryScore:
    metrics: dict[str, float]  # engine.metrics.catalog.TRAJECTORY_KEYS
    frames: np.ndarray  # [N] the frame indices of the trajectory, checked
    ground_truth: np.ndarray  # [N, 4, 4] the ground-truth c2w of those frames (NaN where invalid)
    ate: AteResult  # alignment, per-frame errors and aligned positions of the valid frames (for plots)


def score_trajectory(
    sequence: Sequence,
    trajectory_c2w: np.ndarray,
    frame_indices: np.ndarray | None,
    align: Alignment = "se3",
    align_origin: bool = False,
) -> TrajectoryScore:
    """ATE of a trajectory against the sequence's ground-truth poses, aligned as engine.metrics.trajectory.ate
    says (SE(3) by default, the benchmark's protocol); ValueError naming any problem."""
    trajectory_c2w, frame_indices = _checked_trajectory(sequence, trajectory_c2w, frame_indices)
    ground_truth = sequence.gt_poses[frame_indices]
    result = ate(trajectory_c2w, ground_truth, align, align_origin)
    # RPE over consecutive frames of the trajectory, in frame order
    order = np.argsort(frame_indices)
    relative = rpe(trajectory_c2w[order], ground_truth[order])
    metrics = {
        "ate_cm": result.rmse_cm,
        "ate_mean_cm": result.mean_cm,
        "ate_median_cm": result.median_cm,
        "ate_max_cm": result.max_cm,
        "ate_rot_deg": ate_rotation_deg(trajectory_c2w, ground_truth, result),
        "rpe_trans_cm": relative.trans_rmse_cm,
        "rpe_rot_deg": relative.rot_rmse_deg,
    }
    return TrajectoryScore(metrics, frame_indices, ground_truth, result)


@dataclass
class ReconstructionScore:
    metrics: dict[str, float]  # engine.metrics.catalog.RECONSTRUCTION_KEYS
    scored: trimesh.Trimesh  # the reconstruction as scored: culled, then ICP-aligned onto the ground truth
    ground_truth: trimesh.Trimesh  # the ground truth as scored (culled too under the symmetric protocol)

    def accuracy_map(self) -> DistanceMap:
        """Each vertex of the scored reconstruction with its distance to the ground-truth surface (the Acc
        distance, section 3.3), measured exactly to the triangles (mode "surface": no sampling floor)."""
        vertices = np.asarray(self.scored.vertices)
        return DistanceMap(vertices, np.asarray(self.scored.faces), surface_distance(self.ground_truth, vertices))

    def completion_map(self) -> DistanceMap:
        """Each ground-truth vertex with its distance to the scored reconstruction (the Comp distance)."""
        vertices = np.asarray(self.ground_truth.vertices)
        return DistanceMap(vertices, np.asarray(self.ground_truth.faces), surface_distance(self.scored, vertices))


def score_reconstruction(
    sequence: Sequence,
    mesh: trimesh.Trimesh | Path,
    view_frames: np.ndarray | None = None,
    *,
    protocol: EvalProtocol = "paper",
    gt_mesh: Path | None = None,
    cull: bool = True,
    icp: bool = True,
    mode: DistanceMode = "points",
    n_samples: int = DEFAULT_EVAL_SAMPLES,
    seed: int = 0,
) -> ReconstructionScore:
    """Acc / Comp / Comp% (and precision, recall, F-score) of a mesh against the ground-truth mesh, with
    both meshes as scored (for the distance maps).

    Culling uses the ground-truth poses of `view_frames` (None: every frame of the sequence); see
    evaluate_run. ValueError naming the problem for a missing or unreadable mesh.
    """
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown evaluation protocol {protocol!r}; choose one of: {', '.join(PROTOCOLS)}")
    views = sequence.gt_poses if view_frames is None else sequence.gt_poses[np.sort(view_frames)]
    pred = load_mesh(mesh, "reconstructed mesh")
    gt = load_mesh(_gt_mesh_path(sequence, gt_mesh, protocol), "ground-truth mesh")
    if cull:
        pred = _culled(pred, views, sequence, "reconstructed mesh")
        if protocol == "symmetric":
            gt = _culled(gt, views, sequence, "ground-truth mesh")
    if icp:  # aligned here rather than inside evaluate_reconstruction, so the maps show the mesh as scored
        pred = pred.copy()
        pred.apply_transform(icp_align(pred, gt))
    metrics = evaluate_reconstruction(pred, gt, n_samples=n_samples, seed=seed, icp=False, mode=mode)
    return ReconstructionScore(metrics, pred, gt)


def load_trajectory_for(sequence: Sequence, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM or traj.txt file and match it to `sequence` -> (c2w [M,4,4] OpenGL, frame indices [M]).

    Matching as engine.metrics.trajectory.match_frames: integer stamps are frame indices, others are
    timestamps matched to the sequence's frame timestamps within 0.02 s.
    """
    stamps, c2w = read_trajectory(path)
    finite = np.isfinite(c2w).all(axis=(1, 2)) & np.isfinite(stamps)
    if not finite.all():  # a file that says NaN is broken, not a frame to drop (docs/rest.md "Limits and errors")
        raise ValueError(f"{path}: pose row {int(np.flatnonzero(~finite)[0]) + 1} has a NaN or infinite value")
    try:
        rows, frames = match_frames(stamps, len(sequence), sequence.timestamps)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    return c2w[rows], frames


def load_mesh(mesh: trimesh.Trimesh | Path, role: str) -> trimesh.Trimesh:
    """A triangle mesh from a trimesh object or a mesh file (loaded as is, vertices not merged)."""
    if isinstance(mesh, trimesh.Trimesh):
        return mesh
    path = Path(mesh)
    if not path.is_file():
        raise ValueError(f"{role} {path} does not exist")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ValueError(f"cannot read {role} {path}: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{role} {path} holds no triangles (a point cloud or an empty file?)")
    if not np.isfinite(loaded.vertices).all():
        raise ValueError(f"{role} {path} has vertices that are NaN or infinite")
    return loaded


def format_metrics_table(metrics: dict[str, float]) -> str:
    """A two-column text table of the metrics, known ones labelled with units and in a fixed order."""
    keys = [k for k in METRICS if k in metrics] + [k for k in metrics if k not in METRICS]
    labels = [METRICS[k].description if k in METRICS else k for k in keys]
    width = max([len("metric"), *map(len, labels)])
    lines = [f"{'metric':<{width}}  {'value':>10}", f"{'-' * width}  {'-' * 10}"]
    for key, label in zip(keys, labels):
        value = metrics[key]
        shown = "-" if value is None or not math.isfinite(value) else f"{value:.3f}"
        lines.append(f"{label:<{width}}  {shown:>10}")
    return "\n".join(lines)


def _checked_trajectory(
    sequence: Sequence, trajectory_c2w: np.ndarray, frame_indices: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    trajectory_c2w = np.asarray(trajectory_c2w, dtype=np.float64)
    if trajectory_c2w.ndim != 3 or trajectory_c2w.shape[1:] != (4, 4):
        raise ValueError(f"the trajectory must be camera-to-world poses of shape [N, 4, 4], got {trajectory_c2w.shape}")
    if frame_indices is None:
        frame_indices = np.arange(len(trajectory_c2w))
    frame_indices = np.asarray(frame_indices).reshape(-1)
    if len(frame_indices) != len(trajectory_c2w):
        raise ValueError(f"{len(frame_indices)} frame indices for a trajectory of {len(trajectory_c2w)} poses")
    if not np.issubdtype(frame_indices.dtype, np.integer):
        if not np.all(frame_indices == np.round(frame_indices)):
            raise ValueError("frame indices must be integers")
        frame_indices = frame_indices.astype(np.int64)
    if len(frame_indices) and (frame_indices.min() < 0 or frame_indices.max() >= len(sequence)):
        raise ValueError(
            f"frame indices must lie in 0..{len(sequence) - 1} for sequence {sequence.name!r} of "
            f"{len(sequence)} frames, got {frame_indices.min()}..{frame_indices.max()}"
        )
    if len(np.unique(frame_indices)) != len(frame_indices):
        raise ValueError("the trajectory names some frame index more than once")
    return trajectory_c2w, frame_indices


def _gt_mesh_path(sequence: Sequence, gt_mesh: Path | None, protocol: EvalProtocol) -> Path:
    if gt_mesh is not None:
        if not Path(gt_mesh).is_file():
            raise ValueError(f"ground-truth mesh {gt_mesh} does not exist")
        return Path(gt_mesh)
    # a format without a separate release for evaluation scores against its ground-truth mesh in both
    path = (sequence.paper_gt_mesh_path or sequence.gt_mesh_path) if protocol == "paper" else sequence.gt_mesh_path
    if path is None:
        raise ValueError(
            f"sequence {sequence.name!r} has no ground-truth mesh in the {sequence.format} format, so only its "
            f"trajectory is scored; name a mesh with --gt-mesh to score a reconstruction"
        )
    path = Path(path)
    if not path.is_file():
        where = sequence.extra.get("paper_gt_mesh_source") if protocol == "paper" else None
        hint = f", which comes from {where}" if where else ""
        other = "symmetric" if protocol == "paper" else "paper"
        raise ValueError(
            f"ground-truth mesh {path} does not exist (the {protocol} protocol scores against it{hint}); "
            f"put it there, pass --gt-mesh, or use the {other} protocol"
        )
    return path


def _culled(mesh: trimesh.Trimesh, views: np.ndarray, sequence: Sequence, role: str) -> trimesh.Trimesh:
    # faces longer than the culling resolution are split first, so the result does not depend on how
    # finely the mesh happens to be tessellated (a two-triangle wall is otherwise kept whole)
    culled = cull_mesh(subdivided(mesh, CULL_MAX_EDGE_M), views, sequence.intrinsics)
    if len(culled.faces) == 0:
        raise ValueError(
            f"no part of the {role} is seen by the ground-truth cameras of {sequence.name!r}; is it in the "
            f"dataset's world frame (metres)?"
        )
    return culled
