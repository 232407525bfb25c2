"""The per-sequence SLAM loop: `run_sequence(config, sequence) -> SequenceResult` (engine-spec 1).

Frame 0 anchors the world at its ground-truth (or given) pose and the map is fitted to it. Every later
frame is predicted by constant velocity and tracked against the frozen map; every `mapping.every`-th
frame runs global bundle adjustment over the keyframe ray store and then joins the store. With given
poses (`poses.source` gt | file) tracking is off, BA leaves the poses alone and the output trajectory
is the given one, bit for bit. At the end: the final trajectory (keyframes refined, non-keyframes
re-anchored to their refined keyframe), the mesh, and full-frame renders of held-out frames.
"""
from __future__ import annotations

import math
import random
import resource
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from engine.cli import UserError
from engine.config import ExperimentConfig, validate_config
from engine.data.sequence import DatasetError, Sequence
from engine.mesh.extract import extract_mesh
from engine.metrics.image import depth_l1_cm, psnr
from engine.metrics.trajectory import ate
from engine.results import Progress, RunStatus, SequenceResult
from engine.slam.bounds import scene_bound
from engine.slam.keyframes import KeyframeStore
from engine.slam.mapper import Mapper, MappingStats
from engine.slam.pose import constant_velocity
from engine.slam.scene import FrameTensors, SceneModel, configure_process
from engine.slam.tracker import Diverged, track_frame

RENDER_CHUNK = 8192  # rays per chunk of a full-frame render


def resolve_device(name: str) -> torch.device:
    """torch device for the config's device key; 'cuda' without CUDA is a user error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("device: 'cuda' was asked for but torch sees no CUDA device; use auto or cpu")
    return torch.device(name)


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (the field's initial parameters come from torch's global generator)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@dataclass
class Clock:
    """Wall-clock seconds that count the device's queued work (CUDA kernels run asynchronously)."""

    device: torch.device

    def now(self) -> float:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)  # kernels are asynchronous: wait before reading the clock
        return time.perf_counter()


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


def run_sequence(
    config: ExperimentConfig | dict,
    sequence: Sequence,
    on_progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> SequenceResult:
    """Run the SLAM loop on one sequence and return everything it produced (not yet evaluated).

    on_progress gets a Progress after every frame; should_stop is polled between frames and True stops
    the run with status 'cancelled'. A NaN / exploding loss or a camera jump beyond divergence.max_step_m
    stops it with status 'diverged'. Either way the result holds what was computed up to then.
    """
    config = config if isinstance(config, ExperimentConfig) else validate_config(config)
    configure_process(config.threads)
    if config.field.type == "explicit":  # a mapping-only system with its own per-frame protocol (spec 14)
        from engine.slam.explicit import map_sequence

        return map_sequence(config, sequence, on_progress, should_stop)
    return _SlamRun(config, sequence, on_progress, should_stop).run()


class _SlamRun:
    def __init__(self, config: ExperimentConfig, sequence: Sequence, on_progress, should_stop) -> None:
        self.config = config
        self.sequence = sequence
        self.on_progress = on_progress
        self.should_stop = should_stop
        self.device = resolve_device(config.device)
        self.clock = Clock(self.device)
        self.log: list[str] = []

        given = given_poses(config, sequence)
        self.given = given is not None
        if given is None:
            frames = np.arange(len(sequence))
            self.given_c2w = None
        else:
            frames, self.given_c2w = given
        if config.max_frames is not None:
            frames = frames[: config.max_frames]
            self.given_c2w = None if self.given_c2w is None else self.given_c2w[: config.max_frames]
        self.frames = frames

        bound_poses = sequence.gt_poses[frames] if self.given_c2w is None else self.given_c2w
        self.bound, where = scene_bound(sequence, config.bound, frames, bound_poses)
        self._say(f"scene bound ({where}): " + ", ".join(f"[{lo:.2f}, {hi:.2f}]" for lo, hi in self.bound))

        seed_everything(config.seed)
        self.generator = torch.Generator().manual_seed(config.seed)
        self.scene = SceneModel.build(config, self.bound, self.device)
        self.mapper = Mapper(self.scene, config, self.generator)
        height, width = sequence.intrinsics.height, sequence.intrinsics.width
        self.store = KeyframeStore.for_image(height, width, config.mapping.keyframe_fraction, self.device)
        self.directions = torch.as_tensor(sequence.intrinsics.camera_directions(), device=self.device).reshape(-1, 3)

        n = len(frames)
        self.estimate = np.full((n, 4, 4), np.nan)  # current estimate per processed frame (keyframes refined)
        self.relative = np.full((n, 4, 4), np.nan)  # non-keyframe pose relative to its keyframe, at tracking time
        self.keyframe_positions: list[int] = []
        self.tracking_ms: list[float] = []
        self.mapping_ms: list[float] = []
        self.frame_loss: list[float] = []
        self.ba = MappingStats()
        self.init = MappingStats()

    def _say(self, line: str) -> None:
        self.log.append(line)

    # -- the loop -----------------------------------------------------------------------------------
    def run(self) -> SequenceResult:
        if self.device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(self.device)
        start = self.clock.now()
        status: RunStatus = "succeeded"
        error = None
        done = 0
        try:
            for position in range(len(self.frames)):
                if position > 0 and self.should_stop is not None and self.should_stop():
                    status = "cancelled"
                    self._say(f"cancelled before frame {self.frames[position]}")
                    break
                self._process(position)
                done = position + 1
                self._report(position)
        except Diverged as exc:
            status, error = "diverged", str(exc)
            self._say(f"diverged: {exc}")
        trajectory, raw = self._final_trajectory(done)
        mesh = self._mesh() if done else None
        heldout = self._heldout(done, trajectory) if status != "diverged" else {}
        total_s = self.clock.now() - start
        return SequenceResult(
            sequence=self.sequence.name,
            status=status,
            error=error,
            frame_indices=self.frames[:done].copy(),
            trajectory=trajectory,
            raw_trajectory=raw,
            keyframes=[int(self.frames[p]) for p in self.keyframe_positions if p < done],
            mesh=mesh,
            procedural={"psnr": finite_mean(self.ba.psnr), "depth_l1_cm": 100.0 * finite_mean(self.ba.depth_l1_m)},
            heldout=heldout,
            curves={
                "psnr": self.ba.psnr,
                "depth_l1_cm": [100.0 * v for v in self.ba.depth_l1_m],
                "loss": self.frame_loss,
                "init_psnr": self.init.psnr,
                "init_depth_l1_cm": [100.0 * v for v in self.init.depth_l1_m],
            },
            tracking_ms=self.tracking_ms,
            mapping_ms=self.mapping_ms,
            total_s=total_s,
            model_mb=self.scene.field.size_mb(),
            peak_memory_mb=peak_memory_mb(self.device),
            bound=self.bound,
            config=self.config.model_dump(mode="json"),
            log=self.log,
        )

    def _pose_tensor(self, c2w: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(c2w, dtype=torch.float32, device=self.device)

    def _process(self, position: int) -> None:
        cfg = self.config
        index = int(self.frames[position])
        frame = FrameTensors.from_frame(self.sequence.frame(index), self.directions, self.device)
        progress = position / max(len(self.frames) - 1, 1)
        if position == 0:
            self.estimate[0] = self._anchor_pose()
            begin = self.clock.now()
            self.init = self.mapper.initialise(frame, self._pose_tensor(self.estimate[0]))
            self._say(f"initialisation: {cfg.mapping.first_iters} steps in {self.clock.now() - begin:.1f} s")
            self.frame_loss.append(self.init.loss[-1])
            self._insert_keyframe(0, frame)
            return

        begin = self.clock.now()
        if self.given_c2w is not None:
            self.estimate[position] = self.given_c2w[position]
            self.frame_loss.append(math.nan)
        else:
            previous = self._pose_tensor(self.estimate[position - 1])
            before = self._pose_tensor(self.estimate[position - 2]) if position >= 2 else None
            prediction = constant_velocity(previous, before)
            if cfg.tracking.enabled:
                tracked = track_frame(
                    self.scene, frame, prediction, cfg.tracking, self.generator, progress, cfg.divergence.max_loss
                )
                prediction, loss = tracked.c2w, tracked.loss
            else:
                loss = math.nan
            step = float(torch.linalg.norm(prediction[:3, 3] - previous[:3, 3]))
            if not math.isfinite(step) or step > cfg.divergence.max_step_m:
                raise Diverged(
                    f"frame {index}: the camera moved {step:.3g} m since the previous frame "
                    f"(limit divergence.max_step_m = {cfg.divergence.max_step_m:g})"
                )
            self.estimate[position] = prediction.double().cpu().numpy()
            self.frame_loss.append(loss)
            self.tracking_ms.append(1000.0 * (self.clock.now() - begin))

        if position % cfg.mapping.every == 0:
            self._map(position, frame, progress)
            self._insert_keyframe(position, frame)
        else:
            anchor = self.keyframe_positions[-1]
            self.relative[position] = self.estimate[position] @ np.linalg.inv(self.estimate[anchor])

    def _anchor_pose(self) -> np.ndarray:
        if self.given_c2w is not None:
            return self.given_c2w[0]
        pose = self.sequence.pose_or_none(int(self.frames[0]))
        if pose is None:
            self._say("frame 0 has no ground-truth pose: the world frame is anchored at the identity")
            return np.eye(4)
        return pose

    def _map(self, position: int, frame: FrameTensors, progress: float) -> None:
        begin = self.clock.now()
        keyframes = self._pose_tensor(self.estimate[self.keyframe_positions])
        current = self._pose_tensor(self.estimate[position])
        optimise = self.config.mapping.optimise_poses and not self.given
        refined, refined_current, stats = self.mapper.bundle_adjust(
            self.store, keyframes, frame, current, optimise, progress
        )
        self.ba.loss += stats.loss
        self.ba.psnr += stats.psnr
        self.ba.depth_l1_m += stats.depth_l1_m
        if optimise and len(self.store) >= 2:
            # the first keyframe is the fixed anchor: its pose is not written back (keeps it exact)
            refined64 = refined.double().cpu().numpy()
            for k, kf_position in enumerate(self.keyframe_positions[1:], start=1):
                self.estimate[kf_position] = refined64[k]
            self.estimate[position] = refined_current.double().cpu().numpy()
        self.mapping_ms.append(1000.0 * (self.clock.now() - begin))

    def _insert_keyframe(self, position: int, frame: FrameTensors) -> None:
        self.store.add(int(self.frames[position]), frame.directions, frame.rgb, frame.depth, self.generator)
        self.keyframe_positions.append(position)

    def _report(self, position: int) -> None:
        if self.on_progress is None:
            return
        stage = "init" if position == 0 else "tracking"
        self.on_progress(
            Progress(position, len(self.frames), float(self.frame_loss[-1]), self._running_ate_cm(position + 1), stage)
        )

    def _running_ate_cm(self, done: int) -> float | None:
        gt = self.sequence.gt_poses[self.frames[:done]]
        usable = np.isfinite(gt).all(axis=(1, 2)) & np.isfinite(self.estimate[:done]).all(axis=(1, 2))
        if usable.sum() < 3:
            return None
        return ate(self.estimate[:done], gt).rmse_cm

    # -- the end of a run ---------------------------------------------------------------------------
    def _final_trajectory(self, done: int) -> tuple[np.ndarray, np.ndarray]:
        """(final, raw): raw = current estimates; final re-anchors non-keyframes to their refined keyframe."""
        raw = self.estimate[:done].copy()
        if self.given:
            return raw, raw.copy()
        final = raw.copy()
        keyframes = set(self.keyframe_positions)
        anchor = 0
        for position in range(done):
            if position in keyframes:
                anchor = position
            else:
                final[position] = self.relative[position] @ raw[anchor]
        return final, raw

    def _mesh(self):
        if not all(torch.isfinite(p).all() for p in self.scene.parameters()):
            self._say("no mesh: the map parameters are not finite")
            return None
        return extract_mesh(self.scene.field, self.bound, self.config.mesh_voxel_m)

    def _heldout(self, done: int, trajectory: np.ndarray) -> dict[str, float]:
        """Full-frame PSNR / Depth L1 of evenly spread non-keyframes, rendered at their final poses."""
        keyframes = set(self.keyframe_positions)
        candidates = [p for p in range(done) if p not in keyframes]
        count = min(self.config.heldout_frames, len(candidates))
        if count == 0:
            return {}
        picked = [candidates[int(i)] for i in np.linspace(0, len(candidates) - 1, count).round()]
        scores_psnr, scores_depth = [], []
        for position in dict.fromkeys(picked):
            frame = self.sequence.frame(int(self.frames[position]))
            rgb, depth = self.render_frame(trajectory[position], frame.depth)
            scores_psnr.append(psnr(rgb, frame.rgb))
            if (frame.depth > 0).any():
                scores_depth.append(depth_l1_cm(depth, frame.depth))
        self._say(f"held-out frames: {[int(self.frames[p]) for p in dict.fromkeys(picked)]}")
        return {"psnr": finite_mean(scores_psnr), "depth_l1_cm": finite_mean(scores_depth)}

    def render_frame(self, c2w: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colour [H, W, 3] and depth [H, W] rendered at c2w, samples guided by the sensor depth."""
        height, width = depth.shape
        pose = self._pose_tensor(c2w)
        target = torch.as_tensor(depth, dtype=torch.float32, device=self.device).reshape(-1)
        colours, depths = [], []
        with torch.no_grad():
            for start in range(0, len(target), RENDER_CHUNK):
                chunk = slice(start, start + RENDER_CHUNK)
                origins = pose[:3, 3].expand(len(target[chunk]), 3)
                out = self.scene.render(origins, self.directions[chunk] @ pose[:3, :3].T, target[chunk], 1.0)
                colours.append(out.rgb.detach())
                depths.append(out.depth.detach())
        rgb = torch.cat(colours).reshape(height, width, 3).cpu().numpy()
        return rgb, torch.cat(depths).reshape(height, width).cpu().numpy()


def finite_mean(values: list[float]) -> float:
    """Mean of the finite values; NaN when there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def peak_memory_mb(device: torch.device) -> float:
    """CUDA: peak allocated by torch during the run; CPU: the process's peak resident set size."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 1024**2
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB
