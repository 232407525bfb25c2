"""Run, score and write: the one composition of an engine run on a sequence and its evaluation.

`run_and_evaluate` is what `nerfslam run`, the service's worker and the benches call, so a number on a
board, in docs/benchmarks.md and in a local `metrics.json` comes from the same code. `evaluate_external`
scores a trajectory and a mesh from another system the same way. Both score the trajectory and the
reconstruction separately: a sequence without a ground-truth mesh (or a run whose mesh no camera sees)
still gets its ATE, and each failure is a line in the log naming its cause.

The files a run leaves are named in engine.artifacts (`ARTIFACTS`); the service stores them under these kinds.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from engine.artifacts import artifact_path
from engine.config import ExperimentConfig
from engine.data.sequence import Sequence
from engine.metrics.catalog import DEFAULT_EVAL_SAMPLES
from engine.metrics.evaluate import EvalProtocol, Scores, load_trajectory_for, score
from engine.provenance import collect
from engine.results import Progress, SequenceResult, SequenceStatus, SequenceSummary, Stage, write_summary


@dataclass
class Evaluated:
    """What one sequence produced: its status, error, the summary written as metrics.json (and stored by the
    service as it is) and the files written."""

    status: SequenceStatus
    error: str | None
    summary: SequenceSummary
    files: dict[str, Path] = field(default_factory=dict)
    log: list[str] = field(default_factory=list)


def run_and_evaluate(
    config: ExperimentConfig,
    sequence: Sequence,
    out_dir: Path,
    *,
    on_progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    evaluate: bool = True,
    protocol: EvalProtocol = "paper",
    eval_samples: int = DEFAULT_EVAL_SAMPLES,
    max_model_bytes: float | None = None,
) -> Evaluated:
    """Run the engine on `sequence`, score the result in memory against ground truth, write every artifact once.

    A cancelled run writes nothing and returns status cancelled. A diverged run is scored on what it
    computed (its board cells say so). `evaluate=False` skips scoring (`nerfslam run --no-eval`). The
    reconstruction is scored by `protocol` (engine.metrics.evaluate.PROTOCOLS), which the summary names.
    `max_model_bytes` is the memory budget run_sequence checks once the scene box is known.
    """
    from engine.slam.loop import run_sequence

    result = run_sequence(
        config, sequence, on_progress=on_progress, should_stop=should_stop, max_model_bytes=max_model_bytes
    )
    if result.status == SequenceStatus.CANCELLED:
        cancelled = SequenceSummary(sequence=result.sequence, status=result.status, error=result.error)
        return Evaluated(result.status, result.error, cancelled, {}, result.log)
    scores = None
    if evaluate and result.status in (SequenceStatus.SUCCEEDED, SequenceStatus.DIVERGED) and len(result.frame_indices):
        if on_progress is not None:
            done = len(result.frame_indices)
            on_progress(Progress(done, done, math.nan, None, Stage.EVALUATING))
        mesh = _trimesh_of(result)
        scores = score(
            sequence,
            result.trajectory,
            result.frame_indices,
            mesh,
            raw_trajectory=result.raw_trajectory,
            protocol=protocol,
            n_samples=eval_samples,
        )
        result.metrics = scores.metrics
        result.protocol = protocol
        result.log.extend(scores.notes)
    summary = result.summary()
    files = result.write(out_dir, summary)
    keyframes = np.asarray(result.keyframes, dtype=np.int64)
    files.update(_write_trajectory_plot(out_dir, sequence, result.trajectory, result.frame_indices, scores, keyframes))
    files.update(_write_distance_maps(out_dir, scores))
    return Evaluated(result.status, result.error, summary, files, result.log)


def evaluate_external(
    sequence: Sequence,
    mesh: Path | None,
    trajectory: Path,
    out_dir: Path,
    *,
    protocol: EvalProtocol = "paper",
    eval_samples: int = DEFAULT_EVAL_SAMPLES,
) -> Evaluated:
    """Score a trajectory file (TUM or traj.txt) and optionally a mesh from another system; write the artifacts.

    The trajectory must match the sequence (ValueError naming the file otherwise); a mesh that cannot be
    scored leaves the trajectory's numbers and a note.
    """
    c2w, frames = load_trajectory_for(sequence, trajectory)
    scores = score(sequence, c2w, frames, mesh, protocol=protocol, n_samples=eval_samples)
    if scores.trajectory is None:
        raise ValueError(f"trajectory {trajectory.name}: " + scores.notes[0].removeprefix("no trajectory metrics: "))
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {"trajectory_tum": artifact_path(out_dir, "trajectory_tum")}
    shutil.copyfile(trajectory, files["trajectory_tum"])
    if mesh is not None:
        files["mesh"] = artifact_path(out_dir, "mesh")
        shutil.copyfile(mesh, files["mesh"])
    provenance = collect("cpu", torch.get_num_threads())  # of the evaluation: scoring runs on the CPU
    summary = SequenceSummary.model_validate(
        {
            "sequence": sequence.name,
            "status": SequenceStatus.SUCCEEDED,
            "frames": len(frames),
            "frames_total": len(sequence),
            "protocol": protocol,
            "provenance": provenance,
            **scores.metrics,
        }
    )
    files["metrics"] = artifact_path(out_dir, "metrics")
    files["metrics"].write_text(write_summary(summary))
    files["log"] = artifact_path(out_dir, "log")
    files["log"].write_text("".join(f"{line}\n" for line in scores.notes))
    files.update(_write_trajectory_plot(out_dir, sequence, c2w, frames, scores))
    files.update(_write_distance_maps(out_dir, scores))
    return Evaluated(SequenceStatus.SUCCEEDED, None, summary, files, scores.notes)


def _trimesh_of(result: SequenceResult):
    import trimesh

    mesh = result.mesh
    if mesh is None or len(mesh.faces) == 0:
        return None
    return trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.faces), process=False)


def _write_trajectory_plot(
    out_dir: Path,
    sequence: Sequence,
    c2w: np.ndarray,
    frames: np.ndarray,
    scores: Scores | None,
    keyframes: np.ndarray | None = None,
) -> dict[str, Path]:
    """trajectory_plot.json: the estimate aligned as ATE aligns it, the ground truth and the per-frame error,
    so pages draw the plot without recomputing a metric. Without ground truth: the estimate as it is.

    For the run page's 3D view also the keyframes' camera-to-world poses (OpenGL, moved by the same
    alignment; only engine runs know their keyframes) and the camera's image size and focal lengths."""
    path = artifact_path(out_dir, "trajectory_plot")
    c2w = np.asarray(c2w, dtype=np.float64)
    scored = scores.trajectory if scores is not None else None
    alignment = np.eye(4)
    if scored is None:
        plot = {
            "aligned": False,
            "frames": _floats(frames),
            "estimate_aligned": _rows(c2w[:, :3, 3]),
            "ground_truth": None,
            "error_cm": None,
            "ate_cm": None,
        }
    else:
        valid = scored.ate.valid
        alignment[:3, :3] = scored.ate.scale * scored.ate.rotation
        alignment[:3, 3] = scored.ate.translation
        plot = {
            "aligned": True,
            "frames": _floats(scored.frames[valid]),
            "estimate_aligned": _rows(scored.ate.aligned),
            "ground_truth": _rows(scored.ground_truth[valid, :3, 3]),
            "error_cm": _floats(100.0 * scored.ate.errors),
            "ate_cm": scored.ate.rmse_cm,
        }
    position = {int(f): i for i, f in enumerate(np.asarray(frames).reshape(-1))}
    kept = [int(k) for k in (keyframes if keyframes is not None else []) if int(k) in position]
    plot["keyframes"] = [{"frame": k, "c2w": _rows(alignment @ c2w[position[k]])} for k in kept]
    camera = sequence.intrinsics
    plot["camera"] = {"width": camera.width, "height": camera.height, "fx": camera.fx, "fy": camera.fy}
    path.write_text(json.dumps(plot))
    return {"trajectory_plot": path}


def _write_distance_maps(out_dir: Path, scores: Scores | None) -> dict[str, Path]:
    """accuracy_map.ply and completion_map.ply (engine.mesh.distance_map) of a scored reconstruction."""
    reconstruction = scores.reconstruction if scores is not None else None
    if reconstruction is None:
        return {}
    files = {kind: artifact_path(out_dir, kind) for kind in ("accuracy_map", "completion_map")}
    reconstruction.accuracy_map().write_ply(
        files["accuracy_map"], "the reconstruction as scored; distance_m: to the ground-truth surface (Acc)"
    )
    reconstruction.completion_map().write_ply(
        files["completion_map"], "the ground truth as scored; distance_m: to the reconstruction (Comp)"
    )
    return files


def _floats(values) -> list[float | None]:
    """JSON has no NaN: non-finite values become null (a gap in a plot)."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=float).reshape(-1)]


def _rows(xyz: np.ndarray) -> list[list[float | None]]:
    return [_floats(row) for row in np.asarray(xyz, dtype=float)]
