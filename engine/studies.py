"""The paper's studies as functions that return table rows, on any dataset (printing in engine/commands/studies.py).

- `init_study`: the initialisation phase of Table 2 -- every F x structure is fitted to one posed frame
  for N steps; PSNR / Depth L1 of the training batches (the mean over the last tenth of the steps, the
  paper's procedural metric) and the wall time of the fit.
- `tradeoff_study`: the supplementary's trade-off -- the hybrid encodings across levels x feature dims
  run the full SLAM loop; model size and peak memory beside ATE, PSNR and Depth L1. Each run gets a
  fresh process, so the peak memory (the process's resident set on a CPU) is that run's own.
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from engine.config import ExperimentConfig, ImplicitExperiment, overrides_layer, resolve_preset, validate_config
from engine.errors import UserError
from engine.labels import FIELD_LABELS, STRUCTURE_LABELS
from engine.presets import parse_variant
from engine.data.sequence import Sequence

# F x structure rows of Table 2, with the labels the paper prints
INIT_FIELDS = tuple((FIELD_LABELS[t], t) for t in ("mlp", "dense", "hash", "triplane", "factorisation"))
STRUCTURES = tuple((label, kind) for kind, label in STRUCTURE_LABELS.items())
HYBRID_LABELS = {t: f"Hybrid({FIELD_LABELS[t]})" for t in ("dense+tri", "hash+tri")}
TAIL_FRACTION = 0.1  # the init metrics average the last tenth of the steps (a single batch is noisy)


@dataclass
class InitRow:
    field: str  # paper label: MLP, Dense, Sparse, Tri., Fact.
    structure: str  # Coupled(base), Coupled, Decoupled
    psnr: float  # dB
    depth_l1_cm: float
    time_s: float


@dataclass
class TradeoffRow:
    variant: str  # e.g. Hybrid(Hash+Tri)
    levels: int
    feature_dim: int
    model_mb: float
    peak_memory_mb: float
    ate_cm: float
    psnr: float  # procedural, dB
    depth_l1_cm: float  # procedural
    mapping_ms: float


@dataclass(frozen=True)
class StudyBase:
    """What every study row starts from: a preset and `key=value` overrides."""

    preset: str
    overrides: tuple[str, ...]

    def config(self, row: dict) -> ExperimentConfig:
        """The validated config of one row: the preset, the overrides, then the row's own keys (its field type
        and structure). The preset's keys for that field type (e.g. quick's MLP width) apply beneath them,
        as in `load_config`, so a study row runs the F that the leaderboard runs."""
        return validate_config(resolve_preset(self.preset, overrides_layer(self.overrides), row))


def base_config(preset: str | None, overrides: list[str]) -> StudyBase:
    """The study base of a preset (default paper) and overrides; a bad key fails here, before any row runs."""
    base = StudyBase(preset or "paper", tuple(overrides))
    base.config({})
    return base


def init_study(sequence: Sequence, base: StudyBase, iters: int, frame: int) -> list[InitRow]:
    """Fit every F x structure to frame `frame` at its ground-truth pose for `iters` steps (Table 2)."""
    return [
        init_row(sequence, base.config({"field": {"type": field_type, "structure": structure}}), iters, frame)
        for _, field_type in INIT_FIELDS
        for _, structure in STRUCTURES
    ]


def init_row(sequence: Sequence, config: ExperimentConfig, iters: int, frame: int) -> InitRow:
    """One row of Table 2: the config's F (and structure) fitted to frame `frame` at its ground-truth pose
    for `iters` steps; PSNR / Depth L1 of the last tenth of the steps and the wall time of the fit."""
    from engine.slam.bounds import scene_bound
    from engine.slam.runtime import Clock, finite_mean, resolve_device, seed_everything
    from engine.slam.mapper import Mapper
    from engine.slam.scene import FrameTensors, SceneModel

    if not 0 <= frame < len(sequence):
        raise UserError(f"--frame {frame}: the sequence has frames 0..{len(sequence) - 1}")
    pose = sequence.pose_or_none(frame)
    if pose is None:
        raise UserError(f"--frame {frame} has no valid ground-truth pose; the study needs a posed frame")
    if not isinstance(config, ImplicitExperiment):
        raise UserError(f"field.type {config.field.type}: the initialisation study fits the SLAM loop's F only")
    config = config.model_copy(update={"mapping": config.mapping.model_copy(update={"first_iters": iters})})
    device = resolve_device(config.device)
    clock = Clock(device)
    bound, _ = scene_bound(sequence, config.bound, np.array([frame]), pose[None])
    seed_everything(config.seed)
    scene = SceneModel.build(config, bound, device)
    mapper = Mapper(scene, config, torch.Generator().manual_seed(config.seed))
    directions = torch.as_tensor(sequence.intrinsics.camera_directions(), device=device).reshape(-1, 3)
    tensors = FrameTensors.from_frame(sequence.frame(frame), directions, device)
    start = clock.now()
    stats = mapper.initialise(tensors, torch.as_tensor(pose, dtype=torch.float32, device=device))
    elapsed = clock.now() - start
    tail = max(1, math.ceil(TAIL_FRACTION * len(stats.psnr)))
    return InitRow(
        FIELD_LABELS.get(config.field.type, config.field.type),
        STRUCTURE_LABELS.get(config.field.structure, config.field.structure),
        finite_mean(stats.psnr[-tail:]),
        100.0 * finite_mean(stats.depth_l1_m[-tail:]),
        elapsed,
    )


def tradeoff_study(dataset: Path, base: StudyBase, variants: list[str]) -> list[TradeoffRow]:
    """Run the SLAM loop for every hybrid variant, each in a fresh process; one row per variant."""
    parsed = [parse_variant(v) for v in variants]
    configs = []
    for field_type, levels, dims in parsed:
        # every config is checked before any run
        configs.append(base.config({"field": {"type": field_type, "levels": levels, "feature_dim": dims}}))
    rows = []
    context = multiprocessing.get_context("spawn")  # no fork of a process that holds torch threads
    for (field_type, levels, dims), config in zip(parsed, configs):
        with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=context) as pool:
            summary = pool.submit(_run_and_evaluate, str(dataset), config.model_dump(mode="json")).result()
        rows.append(
            TradeoffRow(
                HYBRID_LABELS[field_type],
                levels,
                dims,
                summary["model_mb"],
                summary["peak_memory_mb"],
                summary["ate_cm"],
                summary["psnr"],
                summary["depth_l1_cm"],
                summary["mapping_ms"],
            )
        )
    return rows


def _run_and_evaluate(dataset: str, config: dict) -> dict[str, float]:
    """In a child process: one SLAM run plus its ATE, as plain numbers."""
    from engine.data import open_sequence
    from engine.metrics.evaluate import score
    from engine.slam.loop import run_sequence

    sequence = open_sequence(Path(dataset))
    result = run_sequence(validate_config(config), sequence)
    # the ATE alone: the trade-off table has no reconstruction column (a sequence without poses: a note, NaN)
    metrics = score(sequence, result.trajectory, result.frame_indices, None).metrics
    timing = result.timing_summary()
    return {
        "model_mb": result.model_mb,
        "peak_memory_mb": result.peak_memory_mb,
        "ate_cm": metrics.get("ate_cm", math.nan),
        "psnr": result.procedural["psnr"],
        "depth_l1_cm": result.procedural["depth_l1_cm"],
        "mapping_ms": timing["mapping_ms"],
    }


def format_table(headers: list[str], rows: list[list[str]]) -> str:
    """A plain-text table with right-aligned columns sized to their widest cell."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([line(headers), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


def init_table(rows: list[InitRow]) -> str:
    """Table 2's layout: F, structure, PSNR, Depth L1, time (to the millisecond: a short fit of a small
    grid takes a few)."""
    return format_table(
        ["F", "Structure", "PSNR[dB]", "Depth L1[cm]", "Time[s]"],
        [[r.field, r.structure, f"{r.psnr:.2f}", f"{r.depth_l1_cm:.2f}", f"{r.time_s:.3f}"] for r in rows],
    )


def tradeoff_table(rows: list[TradeoffRow]) -> str:
    """The supplementary's trade-off layout: variant, levels x dims, size and memory beside the metrics."""
    return format_table(
        ["SLAM", "LxF", "Model[MB]", "Peak mem[MB]", "ATE[cm]", "PSNR[dB]", "Depth L1[cm]", "Mapping[ms]"],
        [
            [r.variant, f"{r.levels}x{r.feature_dim}", f"{r.model_mb:.2f}", f"{r.peak_memory_mb:.0f}", f"{r.ate_cm:.2f}",
             f"{r.psnr:.2f}", f"{r.depth_l1_cm:.2f}", f"{r.mapping_ms:.0f}"]
            for r in rows
        ],
    )  # fmt: skip


__all__ = [
    "InitRow",
    "TradeoffRow",
    "base_config",
    "init_row",
    "init_study",
    "init_table",
    "parse_variant",
    "tradeoff_study",
    "tradeoff_table",
]
