"""Every metric this project reports: its key, how tables label it, its unit and which way is better.

The one place a metric key is spelled: evaluation writes these keys, metrics.json and the service's
database store them, and the boards (`server/scenarios.json` layouts) choose among them by key.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class MetricSpec:
    label: str  # the column label of the paper's tables
    unit: str
    direction: Literal["lower", "higher"]  # which way is better
    precision: int  # decimals shown on boards
    description: str  # the long name, for text tables and help


def _spec(label: str, unit: str, direction: Literal["lower", "higher"], precision: int, description: str) -> MetricSpec:
    return MetricSpec(label, unit, direction, precision, description)


# in the order a text table prints them
METRICS: dict[str, MetricSpec] = {
    "ate_cm": _spec("ATE", "cm", "lower", 2, "ATE RMSE (cm)"),
    "ate_mean_cm": _spec("ATE mean", "cm", "lower", 2, "ATE mean (cm)"),
    "ate_median_cm": _spec("ATE median", "cm", "lower", 2, "ATE median (cm)"),
    "ate_max_cm": _spec("ATE max", "cm", "lower", 2, "ATE max (cm)"),
    "ate_raw_cm": _spec("ATE raw", "cm", "lower", 2, "ATE RMSE of the raw tracked poses (cm)"),
    "ate_rot_deg": _spec("ATE rot.", "deg", "lower", 2, "ATE rotation RMSE after alignment (deg)"),
    "rpe_trans_cm": _spec("RPE", "cm", "lower", 2, "RPE translation RMSE, 1-frame pairs (cm)"),
    "rpe_rot_deg": _spec("RPE rot.", "deg", "lower", 2, "RPE rotation RMSE, 1-frame pairs (deg)"),
    "acc_cm": _spec("Acc.", "cm", "lower", 2, "Acc (cm)"),
    "comp_cm": _spec("Comp.", "cm", "lower", 2, "Comp (cm)"),
    "comp_ratio": _spec("Comp.", "%", "higher", 2, "Comp% (< 5 cm)"),
    "precision": _spec("Precision", "%", "higher", 2, "Precision (%, < 5 cm)"),
    "recall": _spec("Recall", "%", "higher", 2, "Recall (%, < 5 cm)"),
    "fscore": _spec("F-score", "%", "higher", 2, "F-score (%, < 5 cm)"),
    "procedural_psnr": _spec("PSNR", "dB", "higher", 2, "PSNR over mapping iterations (dB)"),
    "procedural_depth_l1_cm": _spec("Depth L1", "cm", "lower", 2, "Depth L1 over mapping iterations (cm)"),
    "heldout_psnr": _spec("PSNR (held-out)", "dB", "higher", 2, "PSNR of held-out full frames (dB)"),
    "heldout_depth_l1_cm": _spec("Depth L1 (held-out)", "cm", "lower", 2, "Depth L1 of held-out full frames (cm)"),
    "tracking_ms": _spec("Tracking", "ms", "lower", 0, "tracking per frame (ms)"),
    "mapping_ms": _spec("Mapping", "ms", "lower", 0, "mapping per call (ms)"),
    "total_s": _spec("Wall", "s", "lower", 1, "total wall time (s)"),
    "model_mb": _spec("Model", "MB", "lower", 2, "model size (MiB of parameters)"),
    "peak_memory_mb": _spec("Memory", "MB", "lower", 0, "peak memory (MiB)"),
}

# the keys that scoring against ground truth produces (the rest come from the run itself)
TRAJECTORY_KEYS = ("ate_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "ate_rot_deg", "rpe_trans_cm", "rpe_rot_deg")
RECONSTRUCTION_KEYS = ("acc_cm", "comp_cm", "comp_ratio", "precision", "recall", "fscore")


DEFAULT_EVAL_SAMPLES = 200_000  # surface samples per mesh for Acc / Comp (docs/protocol.md)

# the keys measured in time, which compare only between runs on the same hardware
TIMING_KEYS = ("tracking_ms", "mapping_ms", "total_s")

# how a trajectory is aligned to the ground truth before ATE (engine.metrics.trajectory.ate): se3, the
# benchmark's protocol; sim3 with scale, for monocular systems; none with --align-origin; here so the command
# line lists them without loading the metrics
Alignment = Literal["se3", "sim3", "none"]
ALIGNMENTS: tuple[Alignment, ...] = ("se3", "sim3", "none")
