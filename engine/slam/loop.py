"""The SLAM driver: `run_sequence(config, sequence) -> SequenceResult` for any SLAM system.

The driver does what every run shares: it picks the frames (and their given poses), the scene box and the
seeds, builds the system the config names (engine.slam.system), feeds it the frames in order, stops on
cancellation or divergence with what was computed so far, reports progress, and at the end asks the
system for its trajectory and mesh and renders held-out frames in full for PSNR / Depth L1.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from engine.config import ExperimentConfig, ExplicitExperiment, ImplicitExperiment, validate_config
from engine.errors import DatasetError
from engine.data.sequence import Sequence
from engine.errors import UserError
from engine.metrics.image import depth_l1_cm, psnr
from engine.metrics.trajectory import ate
from engine.plugins import provenance as plugin_versions
from engine.provenance import collect
from engine.results import Progress, SequenceResult, SequenceStatus
from engine.slam.bounds import scene_bound
from engine.slam.explicit import ExplicitSystem
from engine.slam.implicit import ImplicitSystem
from engine.slam.runtime import Clock, device_name, finite_mean, peak_memory_mb, resolve_device, seed_everything
from engine.process import configure_process
from engine.slam.system import SlamSystem, SystemContext
from engine.slam.tracker import Diverged


def given_poses(config: ExperimentConfig, sequence: Sequence) -> tuple[np.ndarray, np.ndarray] | None:
    """(frame indices [M], c2w [M, 4, 4]) for mapping from external poses, or None when tracking."""
    source = config.poses.source
    if source == "track":
        return None
    if source == "gt":
        frames = np.flatnonzero(sequence.valid)
        if len(frames) == 0:
            raise DatasetError(f"{sequence.root}: poses.source is 'gt' but no frame has a valid ground-truth pose")
        return frames, sequence.gt_poses[frames]
    from engine.metrics.evaluate import load_trajectory_for

    assert config.poses.path is not None  # PosesConfig requires a path with source 'file'
    path = Path(config.poses.path)
    try:
        c2w, frames = load_trajectory_for(sequence, path)
    except ValueError as exc:
        raise UserError(f"poses.path: {exc}") from None
    order = np.argsort(frames)
    frames, c2w = frames[order], c2w[order]
    finite = np.isfinite(c2w).all(axis=(1, 2))
    if not finite.any():
        raise UserError(f"poses.path: {path} holds no finite pose for any frame of {sequence.name}")
    return frames[finite], c2w[finite]


def _check_budget(config: ExperimentConfig, bound: np.ndarray, where: str, max_model_bytes: float) -> None:
    from engine.budget import over_budget

    issues = over_budget(config, bound, max_model_bytes)
    if issues:
        raise UserError("; ".join(f"{key}: {message} (scene box {where})" for key, message in issues))


def run_sequence(
    config: ExperimentConfig | dict,
    sequence: Sequence,
    on_progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    max_model_bytes: float | None = None,
) -> SequenceResult:
    """Run the config's SLAM system on one sequence and return everything it produced (not yet evaluated).

    on_progress gets a Progress after every frame; should_stop is polled between frames and True stops
    the run with status 'cancelled'. A NaN / exploding loss or a camera jump beyond divergence.max_step_m
    stops it with status 'diverged'. Either way the result holds what was computed up to then.
    max_model_bytes (a service worker's memory budget) refuses, before anything is allocated, a config whose
    field or mesh grid would pass it over this sequence's box: a UserError naming the key.
    """
    config = config if isinstance(config, ImplicitExperiment | ExplicitExperiment) else validate_config(config)
    configure_process(config.threads)
    device = resolve_device(config.device)
    clock = Clock(device)
    log: list[str] = []
    given = given_poses(config, sequence)
    frames, given_c2w = (np.arange(len(sequence)), None) if given is None else given
    if config.max_frames is not None:
        frames = frames[: config.max_frames]
        given_c2w = None if given_c2w is None else given_c2w[: config.max_frames]
    bound_poses = sequence.gt_poses[frames] if given_c2w is None else given_c2w
    bound, where = scene_bound(sequence, config.bound, frames, bound_poses)
    log.append(f"scene bound ({where}): " + ", ".join(f"[{lo:.2f}, {hi:.2f}]" for lo, hi in bound))
    if max_model_bytes is not None:
        _check_budget(config, bound, where, max_model_bytes)

    seed_everything(config.seed)
    ctx = SystemContext(frames, given_c2w, bound, log)
    system: SlamSystem
    if isinstance(config, ExplicitExperiment):
        system = ExplicitSystem(config, sequence, ctx, device, clock)
    else:
        system = ImplicitSystem(config, sequence, ctx, device, clock)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)

    start = clock.now()
    status, error, done = SequenceStatus.SUCCEEDED, None, 0
    losses: list[float] = []
    try:
        for position, index in enumerate(frames):
            if position > 0 and should_stop is not None and should_stop():
                status = SequenceStatus.CANCELLED
                log.append(f"cancelled before frame {index}")
                break
            frame = sequence.frame(int(index))
            report = system.first_frame(frame) if position == 0 else system.step(position, frame)
            done = position + 1
            losses.append(report.loss)
            if on_progress is not None:
                running = _running_ate_cm(sequence, frames[:done], system.estimates(done))
                on_progress(Progress(done, len(frames), report.loss, running, report.stage))
    except Diverged as exc:
        status, error = SequenceStatus.DIVERGED, str(exc)
        log.append(f"diverged: {exc}")
    trajectory, raw = system.finish(done)
    mesh = system.mesh() if done else None
    heldout = (
        _heldout(system, sequence, frames[:done], trajectory, config.heldout_frames, log)
        if (status != SequenceStatus.DIVERGED)
        else {}
    )
    total_s = clock.now() - start
    keyframes = [int(frames[p]) for p in system.keyframe_positions if p < done]
    return SequenceResult(
        sequence=sequence.name,
        status=status,
        error=error,
        frame_indices=np.asarray(frames[:done]).copy(),
        trajectory=trajectory,
        raw_trajectory=raw,
        keyframes=keyframes,
        mesh=mesh,
        procedural=system.procedural(),
        heldout=heldout,
        curves={**system.curves(), "loss": losses},
        tracking_ms=system.tracking_ms,
        mapping_ms=system.mapping_ms,
        total_s=total_s,
        model_mb=system.size_mb(),
        peak_memory_mb=peak_memory_mb(device),
        bound=bound,
        config=config.model_dump(mode="json"),
        provenance=collect(device_name(device), torch.get_num_threads(), plugin_versions(config.model_dump())),
        frames_total=len(sequence),
        log=log,
    )


def _running_ate_cm(sequence: Sequence, frames: np.ndarray, estimates: np.ndarray) -> float | None:
    """ATE of the estimates so far against the ground truth (None until 3 frames have both)."""
    gt = sequence.gt_poses[frames]
    usable = np.isfinite(gt).all(axis=(1, 2)) & np.isfinite(estimates).all(axis=(1, 2))
    if usable.sum() < 3:
        return None
    return ate(estimates, gt).rmse_cm


def _heldout(
    system: SlamSystem, sequence: Sequence, frames: np.ndarray, trajectory: np.ndarray, count: int, log: list[str]
) -> dict[str, float]:
    """Full-frame PSNR / Depth L1 of evenly spread non-keyframes, rendered at their final poses."""
    keyframes = set(system.keyframe_positions)
    candidates = [p for p in range(len(frames)) if p not in keyframes]
    count = min(count, len(candidates))
    if count == 0:
        return {}
    picked = list(dict.fromkeys(candidates[int(i)] for i in np.linspace(0, len(candidates) - 1, count).round()))
    scores_psnr, scores_depth = [], []
    for position in picked:
        frame = sequence.frame(int(frames[position]))
        rgb, depth = system.render(trajectory[position], frame.depth)
        scores_psnr.append(psnr(rgb, frame.rgb))
        if (frame.depth > 0).any():
            scores_depth.append(depth_l1_cm(depth, frame.depth))
    log.append(f"held-out frames: {[int(frames[p]) for p in picked]}")
    return {"psnr": finite_mean(scores_psnr), "depth_l1_cm": finite_mean(scores_depth)}
