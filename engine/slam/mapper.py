"""Map optimisation: first-frame initialisation and global bundle adjustment (engine-spec 9).

One Adam over the map for the whole run (its state persists across calls), groups per parameter kind
with the field's learning rates; a learnable parameter of G (beta, NeuS sharpness) joins the decoder
group's rate. Bundle adjustment draws its rays from the keyframe store plus the current frame; keyframe
poses (the first stays fixed) and the current pose get a fresh Adam each call that steps every
`pose_step_every` iterations on the gradients summed since its last step.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from engine.config import ExperimentConfig
from engine.slam.keyframes import KeyframeStore, sample_without_replacement
from engine.slam.pose import PoseParameters
from engine.slam.scene import FrameTensors, SceneModel
from engine.slam.tracker import check_loss


@dataclass
class MappingStats:
    """Per-iteration procedural metrics of the training batch, before each step (the paper's PSNR / Depth L1)."""

    loss: list[float] = field(default_factory=list)
    psnr: list[float] = field(default_factory=list)
    depth_l1_m: list[float] = field(default_factory=list)

    def record(self, terms) -> None:
        self.loss.append(terms.total.item())
        self.psnr.append(terms.psnr)
        self.depth_l1_m.append(terms.depth_l1.item())


class Mapper:
    """Owns the map optimiser; `initialise` fits frame 0, `bundle_adjust` runs one mapping call."""

    def __init__(self, scene: SceneModel, config: ExperimentConfig, generator: torch.Generator) -> None:
        self.scene = scene
        self.config = config
        self.generator = generator
        groups = scene.field.param_groups(config.field.lr)
        renderer_params = [p for p in scene.renderer.parameters() if p.requires_grad]
        if renderer_params:
            groups.append({"name": "renderer", "params": renderer_params, "lr": config.field.lr.decoder})
        self.optimizer = torch.optim.Adam(groups)

    def _pixels(self, frame: FrameTensors, count: int) -> torch.Tensor:
        total = frame.height * frame.width
        return sample_without_replacement(total, min(count, total), self.generator).to(frame.depth.device)

    def map_step(self, loss: torch.Tensor) -> None:
        """One step of the map optimiser on `loss` (its gradients are cleared first)."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()

    def initialise(self, frame: FrameTensors, c2w: torch.Tensor) -> MappingStats:
        """Fit the map to frame 0 at its given pose for mapping.first_iters steps on random full-image pixels."""
        cfg = self.config.mapping
        stats = MappingStats()
        for step in range(cfg.first_iters):
            chosen = self._pixels(frame, cfg.first_pixels)
            terms = self.scene.loss(c2w, frame.directions[chosen], frame.rgb[chosen], frame.depth[chosen], 0.0)
            check_loss(terms.total.item(), self.config.divergence.max_loss, f"initialisation step {step}")
            stats.record(terms)
            self.map_step(terms.total)
        return stats

    def bundle_adjust(
        self,
        store: KeyframeStore,
        keyframe_poses: torch.Tensor,
        frame: FrameTensors,
        current: torch.Tensor,
        optimise_poses: bool,
        progress: float,
    ) -> tuple[torch.Tensor, torch.Tensor, MappingStats]:
        """One mapping call; returns (keyframe poses [K, 4, 4], current pose [4, 4], per-iteration stats).

        keyframe_poses are the poses of the store's keyframes in store order. Poses are optimised only
        with `optimise_poses` and at least two stored keyframes (the first is the fixed world anchor).
        """
        cfg = self.config.mapping
        n_kf = len(store)
        optimise_poses = optimise_poses and n_kf >= 2
        pose_params = pose_optimizer = None
        if optimise_poses:
            pose_params = PoseParameters(torch.cat([keyframe_poses[1:], current[None]]))
            pose_optimizer = torch.optim.Adam(pose_params.param_groups(cfg.lr_rot, cfg.lr_trans))
        fixed = torch.cat([keyframe_poses, current[None]])  # index n_kf = the current frame
        current_rays = max(cfg.pixels // n_kf, cfg.min_current_pixels)
        stats = MappingStats()
        for step in range(cfg.iters):
            poses = fixed if pose_params is None else torch.cat([keyframe_poses[:1], pose_params.matrices()])
            batch = store.sample(cfg.pixels, self.generator)
            chosen = self._pixels(frame, current_rays)
            owner = torch.cat([batch.keyframe, torch.full((len(chosen),), n_kf, device=chosen.device)])
            terms = self.scene.loss(
                poses[owner],
                torch.cat([batch.directions, frame.directions[chosen]]),
                torch.cat([batch.rgb, frame.rgb[chosen]]),
                torch.cat([batch.depth, frame.depth[chosen]]),
                progress,
            )
            check_loss(terms.total.item(), self.config.divergence.max_loss, f"mapping at frame {frame.index}, step {step}")
            stats.record(terms)
            self.map_step(terms.total)  # pose gradients are not cleared here: they sum until the pose step
            if pose_optimizer is not None and (step + 1) % cfg.pose_step_every == 0:
                pose_optimizer.step()
                pose_optimizer.zero_grad(set_to_none=True)
        if pose_params is None:
            return keyframe_poses, current, stats
        refined = torch.cat([keyframe_poses[:1], pose_params.matrices().detach()])
        return refined[:n_kf], refined[n_kf], stats
