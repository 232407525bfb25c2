"""The unified SLAM loop of the paper (section 3) as a SLAM system: track every frame, map every n-th.

Frame 0 anchors the world at its ground-truth (or given) pose and the map is fitted to it. Every later
frame is predicted by constant velocity and tracked against the frozen map; every `mapping.every`-th
frame runs global bundle adjustment over the keyframe ray store and then joins the store. With given
poses (`poses.source` gt | file) tracking is off, BA leaves the poses alone and the output trajectory
is the given one, bit for bit. The final trajectory has keyframes refined and non-keyframes re-anchored
to their refined keyframe (docs/protocol.md, ATE).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from engine.config import ImplicitExperiment
from engine.data.sequence import Frame, Sequence
from engine.fields.field import Field
from engine.mesh.extract import extract_mesh
from engine.mesh import Mesh
from engine.results import Stage
from engine.slam.keyframes import KeyframeStore
from engine.slam.mapper import Mapper, MappingStats
from engine.slam.pose import constant_velocity
from engine.slam.runtime import Clock, finite_mean
from engine.slam.scene import FrameTensors, SceneModel
from engine.slam.system import StepReport, SystemContext
from engine.slam.tracker import Diverged, track_frame

RENDER_CHUNK = 8192  # rays per chunk of a full-frame render


class ImplicitSystem:
    """Tracker, mapper, keyframe ray store and the pose estimates of one run (engine.slam.system.SlamSystem)."""

    def __init__(
        self, config: ImplicitExperiment, sequence: Sequence, ctx: SystemContext, device: torch.device, clock: Clock
    ) -> None:
        self.config, self.sequence, self.ctx = config, sequence, ctx
        self.device, self.clock = device, clock
        self.given = ctx.given_c2w is not None
        self.generator = torch.Generator().manual_seed(config.seed)
        self.scene = SceneModel.build(config, ctx.bound, device)
        self.mapper = Mapper(self.scene, config, self.generator)
        height, width = sequence.intrinsics.height, sequence.intrinsics.width
        self.store = KeyframeStore.for_image(height, width, config.mapping.keyframe_fraction, device)
        self.directions = torch.as_tensor(sequence.intrinsics.camera_directions(), device=device).reshape(-1, 3)

        n = len(ctx.frames)
        self.estimate = np.full((n, 4, 4), np.nan)  # current estimate per processed frame (keyframes refined)
        self.relative = np.full((n, 4, 4), np.nan)  # non-keyframe pose relative to its keyframe, at tracking time
        self.keyframe_positions: list[int] = []
        self.tracking_ms: list[float] = []
        self.mapping_ms: list[float] = []
        self.ba = MappingStats()
        self.init = MappingStats()

    def _pose_tensor(self, c2w: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(c2w, dtype=torch.float32, device=self.device)

    def _progress(self, position: int) -> float:
        return position / max(len(self.ctx.frames) - 1, 1)

    def first_frame(self, frame: Frame) -> StepReport:
        tensors = FrameTensors.from_frame(frame, self.directions, self.device)
        self.estimate[0] = self._anchor_pose()
        begin = self.clock.now()
        self.init = self.mapper.initialise(tensors, self._pose_tensor(self.estimate[0]))
        self.ctx.log.append(
            f"initialisation: {self.config.mapping.first_iters} steps in {self.clock.now() - begin:.1f} s"
        )
        self._insert_keyframe(0, tensors)
        return StepReport(float(self.init.loss[-1]), Stage.INIT)

    def step(self, position: int, frame: Frame) -> StepReport:
        cfg = self.config
        tensors = FrameTensors.from_frame(frame, self.directions, self.device)
        progress = self._progress(position)
        begin = self.clock.now()
        if self.ctx.given_c2w is not None:
            self.estimate[position] = self.ctx.given_c2w[position]
            loss = math.nan
        else:
            previous = self._pose_tensor(self.estimate[position - 1])
            before = self._pose_tensor(self.estimate[position - 2]) if position >= 2 else None
            prediction = constant_velocity(previous, before)
            if cfg.tracking.enabled:
                tracked = track_frame(
                    self.scene, tensors, prediction, cfg.tracking, self.generator, progress, cfg.divergence.max_loss
                )
                prediction, loss = tracked.c2w, tracked.loss
            else:
                loss = math.nan
            step = float(torch.linalg.norm(prediction[:3, 3] - previous[:3, 3]))
            if not math.isfinite(step) or step > cfg.divergence.max_step_m:
                raise Diverged(
                    f"frame {frame.index}: the camera moved {step:.3g} m since the previous frame "
                    f"(limit divergence.max_step_m = {cfg.divergence.max_step_m:g})"
                )
            self.estimate[position] = prediction.double().cpu().numpy()
            self.tracking_ms.append(1000.0 * (self.clock.now() - begin))

        if position % cfg.mapping.every == 0:
            self._map(position, tensors, progress)
            self._insert_keyframe(position, tensors)
        else:
            anchor = self.keyframe_positions[-1]
            self.relative[position] = self.estimate[position] @ np.linalg.inv(self.estimate[anchor])
        return StepReport(float(loss), Stage.TRACKING)

    def _anchor_pose(self) -> np.ndarray:
        if self.ctx.given_c2w is not None:
            return self.ctx.given_c2w[0]
        pose = self.sequence.pose_or_none(int(self.ctx.frames[0]))
        if pose is None:
            self.ctx.log.append("frame 0 has no ground-truth pose: the world frame is anchored at the identity")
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
        self.store.add(int(self.ctx.frames[position]), frame.directions, frame.rgb, frame.depth, self.generator)
        self.keyframe_positions.append(position)

    def estimates(self, done: int) -> np.ndarray:
        return self.estimate[:done]

    def finish(self, done: int) -> tuple[np.ndarray, np.ndarray]:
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

    @property
    def _field(self) -> Field:
        """The scene's F; SceneModel.build makes it with build_field, so it is a Field."""
        field = self.scene.field
        assert isinstance(field, Field)
        return field

    def mesh(self) -> Mesh | None:
        if not all(torch.isfinite(p).all() for p in self.scene.parameters()):
            self.ctx.log.append("no mesh: the map parameters are not finite")
            return None
        return extract_mesh(self._field, self.ctx.bound, self.config.mesh_voxel_m)

    def render(self, c2w: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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

    def size_mb(self) -> float:
        return self._field.size_mb()

    def procedural(self) -> dict[str, float]:
        return {"psnr": finite_mean(self.ba.psnr), "depth_l1_cm": 100.0 * finite_mean(self.ba.depth_l1_m)}

    def curves(self) -> dict[str, list[float]]:
        return {
            "psnr": self.ba.psnr,
            "depth_l1_cm": [100.0 * v for v in self.ba.depth_l1_m],
            "init_psnr": self.init.psnr,
            "init_depth_l1_cm": [100.0 * v for v in self.init.depth_l1_m],
        }
