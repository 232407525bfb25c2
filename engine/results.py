"""What one engine run on one sequence returns, and the one writer that puts it on disk.

This is the contract between the engine and its callers (the CLI and the worker). Evaluation against
ground truth (ATE, Acc/Comp) is a separate step in `engine.metrics` and lands in `metrics`.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, create_model

from engine.artifacts import artifact_path
from engine.mesh import Mesh
from engine.metrics.catalog import METRICS
from engine.provenance import Provenance


class SequenceStatus(StrEnum):
    """How an engine run (or an evaluation) of one sequence ended."""

    SUCCEEDED = "succeeded"
    DIVERGED = "diverged"  # stopped by the divergence guard; what was computed up to then is kept and scored
    CANCELLED = "cancelled"
    FAILED = "failed"


class Stage(StrEnum):
    INIT = "init"
    TRACKING = "tracking"
    MAPPING = "mapping"
    MESHING = "meshing"
    EVALUATING = "evaluating"


@dataclass
class Progress:
    """Sent to `on_progress` after every frame, and at each stage after the last one."""

    frames_done: int  # frames processed so far, 1..total
    total: int
    loss: float
    ate_cm: float | None  # running ATE over the frames so far, where ground truth exists
    stage: Stage = Stage.TRACKING


@dataclass
class SequenceResult:
    sequence: str
    status: SequenceStatus
    error: str | None
    frame_indices: np.ndarray  # [N] indices of the processed frames
    trajectory: np.ndarray  # [N, 4, 4] final c2w (OpenGL): keyframes BA-refined, others re-anchored
    raw_trajectory: np.ndarray  # [N, 4, 4] the poses as tracked, before re-anchoring
    keyframes: list[int]
    mesh: Mesh | None
    procedural: dict[str, float]  # psnr (dB), depth_l1_cm: means over mapping iterations (paper's protocol)
    heldout: dict[str, float]  # psnr, depth_l1_cm of full-frame renders of held-out frames at the end
    curves: dict[str, list[float]]  # per mapping iteration: "psnr", "depth_l1_cm"; per frame: "loss"
    tracking_ms: list[float]  # wall ms per tracked frame
    mapping_ms: list[float]  # wall ms per mapping call
    total_s: float
    model_mb: float  # parameters only, MiB
    peak_memory_mb: float
    bound: np.ndarray  # [3, 2] the scene bound used
    config: dict  # the complete resolved config
    provenance: Provenance | None = None  # code, libraries and machine of the run
    metrics: dict[str, float] = field(default_factory=dict)  # filled by evaluation (ate_cm, acc_cm, ...)
    protocol: str | None = None  # the evaluation protocol of the reconstruction metrics, once scored
    frames_total: int | None = None  # the sequence's frames (frame_indices may stop short: max_frames, a stop)
    log: list[str] = field(default_factory=list)

    def timing_summary(self) -> dict[str, float]:
        mean = lambda xs: float(np.mean(xs)) if len(xs) else math.nan  # noqa: E731
        return {
            "tracking_ms": mean(self.tracking_ms),
            "mapping_ms": mean(self.mapping_ms),
            "total_s": self.total_s,
            "model_mb": self.model_mb,
            "peak_memory_mb": self.peak_memory_mb,
        }

    def summary(self) -> SequenceSummary:
        """The SequenceSummary written as metrics.json and stored by the service as it is."""
        return SequenceSummary.model_validate(
            {
                "sequence": self.sequence,
                "status": self.status,
                "error": self.error,
                "frames": int(len(self.frame_indices)),
                "frames_total": self.frames_total,
                "keyframes": len(self.keyframes),
                **{k: finite_or_none(v) for k, v in self.metrics.items()},
                "procedural_psnr": finite_or_none(self.procedural.get("psnr")),
                "procedural_depth_l1_cm": finite_or_none(self.procedural.get("depth_l1_cm")),
                "heldout_psnr": finite_or_none(self.heldout.get("psnr")),
                "heldout_depth_l1_cm": finite_or_none(self.heldout.get("depth_l1_cm")),
                **{k: finite_or_none(v) for k, v in self.timing_summary().items()},
                "bound": self.bound.tolist(),
                "protocol": self.protocol,
                "provenance": self.provenance,
            }
        )

    def write(self, out_dir: Path, summary: SequenceSummary | None = None) -> dict[str, Path]:
        """Write every artifact into out_dir, metrics.json from `summary` (this result's, made here when not
        given); returns {kind: path}. The only writer of run outputs."""
        from engine.metrics.trajectory import write_replica_traj, write_tum_trajectory

        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        kinds = ("trajectory_tum", "trajectory_replica", "trajectory_raw", "metrics", "curves", "config", "log")
        paths = {kind: artifact_path(out_dir, kind) for kind in kinds}
        write_tum_trajectory(paths["trajectory_tum"], self.trajectory, self.frame_indices.astype(float))
        write_replica_traj(paths["trajectory_replica"], self.trajectory)
        write_tum_trajectory(paths["trajectory_raw"], self.raw_trajectory, self.frame_indices.astype(float))
        paths["metrics"].write_text(write_summary(summary or self.summary()))
        curves = {**self.curves, "tracking_ms": self.tracking_ms, "mapping_ms": self.mapping_ms}
        paths["curves"].write_text(json.dumps(curves))
        paths["config"].write_text(json.dumps(self.config, indent=2))
        paths["log"].write_text("\n".join(self.log) + ("\n" if self.log else ""))
        if self.mesh is not None:
            paths["mesh"] = artifact_path(out_dir, "mesh")
            self.mesh.write_ply(paths["mesh"])
        return paths


def finite_or_none(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


class _SummaryBase(BaseModel):
    model_config = ConfigDict(extra="forbid")

    sequence: str
    status: SequenceStatus
    error: str | None = None
    frames: int | None = None  # the frames the result covers: processed, or the poses a trajectory file gives
    frames_total: int | None = None  # the sequence's frames
    keyframes: int | None = None
    bound: list[list[float]] | None = None
    protocol: str | None = None  # the evaluation protocol of the reconstruction metrics (docs/protocol.md)
    provenance: Provenance | None = None


# The schema of metrics.json and of one sequence's metrics in the service's database: the run's own fields
# plus every metric of the catalog (None where it was not computed). Built from the catalog so a metric
# key is spelled in one place.
SequenceSummary: type[_SummaryBase] = create_model(  # type: ignore[call-overload]
    "SequenceSummary",
    __base__=_SummaryBase,
    __doc__="One sequence's result as stored: status, counts, every metric of engine.metrics.catalog.",
    **{key: (float | None, None) for key in METRICS},
)


def write_summary(summary: SequenceSummary) -> str:
    """metrics.json's text: the summary's fields in catalog order, those never set left out, a metric that is not
    finite as null (JSON has no NaN)."""
    return summary.model_dump_json(indent=2, exclude_unset=True)


__all__ = ["Progress", "SequenceResult", "SequenceStatus", "SequenceSummary", "Stage"]
