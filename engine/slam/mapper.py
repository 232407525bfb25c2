"""Map optimisation: first-frame initialisation and global bundle adjustment (paper section 3.2 and the
supplementary's Implementation Details; docs/protocol.md, "first frame", "global BA", "map optimiser").

One Adam over the map for the whole run (its state persists across calls; `mapping.optimizer` picks
torch's Adam or the lazy SparseAdam of engine/fields/sparse_adam.py), groups per parameter kind
with the field's learning rates; a learnable parameter of G (beta, NeuS sharpness) joins the decoder
group's rate. Bundle adjustment draws its rays from the keyframe store plus the current frame; keyframe
poses (the first stays fixed) and the current pose step every `pose_step_every` iterations on the
gradients summed since their last step. With `pose_moments: per_call` they get a fresh Adam each call, as
in the reference implementation: Adam's first step is lr times the sign of the gradient, so every call
moves every keyframe by about lr per parameter, however noisy its few rays make its gradient. With `persistent` each
pose keeps its parameters and Adam moments from call to call, and a gradient that keeps changing sign
averages out in the first moment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from engine.config import ImplicitExperiment
from engine.fields.encoding import Encoding
from engine.fields.sparse_adam import SparseAdam
from engine.plugins import field_plugin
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

    def __init__(self, scene: SceneModel, config: ImplicitExperiment, generator: torch.Generator) -> None:
        self.scene = scene
        self.config = config
        self.generator = generator
        groups = scene.field.param_groups(config.field.lr)
        renderer_params = [p for p in scene.renderer.parameters() if p.requires_grad]
        if renderer_params:
            groups.append({"name": "renderer", "params": renderer_params, "lr": config.field.lr.decoder})
        self.optimizer = self._map_optimizer(groups, config.mapping.optimizer)
        # pose_moments 'persistent': the pose parameters of every frame that has joined BA, by frame index,
        # and one Adam over all of them (a pose that is not in a call has no gradient and is not stepped)
        self.persistent_poses: dict[int, PoseParameters] = {}
        self.persistent_pose_optimizer: torch.optim.Adam | None = None

    def _map_optimizer(self, groups: list[dict], kind: str) -> torch.optim.Optimizer:
        """`mapping.optimizer`: adam, or sparse_adam with the grids' gradients sparse over the touched rows."""
        if kind not in ("adam", "sparse_adam"):
            raise ValueError(f"mapping.optimizer: unknown optimiser '{kind}'; choose adam or sparse_adam")
        sparse = kind == "sparse_adam"
        # the encodings of the kinds the field's plugin declares sparse (dense, hash, the hybrids' grid) read
        # sparse_grad and then give row-sparse gradients; SparseAdam steps every other parameter as Adam does
        sparse_kinds = set(field_plugin(self.config.field.type).sparse_kinds)
        for module in self.scene.field.modules():
            if isinstance(module, Encoding) and sparse_kinds & set(module.parameter_kinds()):
                module.sparse_grad = sparse
        return SparseAdam(groups) if sparse else torch.optim.Adam(groups)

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
        pose_params, pose_optimizer = None, None
        if optimise_poses and cfg.pose_moments == "persistent":
            frame_ids = [*store.frame_ids[1:], frame.index]
            pose_params = [self._persistent_pose(i, c2w) for i, c2w in zip(frame_ids, [*keyframe_poses[1:], current])]
            pose_optimizer = self.persistent_pose_optimizer
        elif optimise_poses:
            pose_params = [PoseParameters(torch.cat([keyframe_poses[1:], current[None]]))]
            pose_optimizer = torch.optim.Adam(pose_params[0].param_groups(cfg.lr_rot, cfg.lr_trans))
        fixed = torch.cat([keyframe_poses, current[None]])  # index n_kf = the current frame
        current_rays = max(cfg.pixels // n_kf, cfg.min_current_pixels)
        stats = MappingStats()
        for step in range(cfg.iters):
            poses = (
                fixed if pose_params is None else torch.cat([keyframe_poses[:1], *(p.matrices() for p in pose_params)])
            )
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
            check_loss(
                terms.total.item(), self.config.divergence.max_loss, f"mapping at frame {frame.index}, step {step}"
            )
            stats.record(terms)
            self.map_step(terms.total)  # pose gradients are not cleared here: they sum until the pose step
            if pose_optimizer is not None and (step + 1) % cfg.pose_step_every == 0:
                pose_optimizer.step()
                pose_optimizer.zero_grad(set_to_none=True)
        if pose_params is None:
            return keyframe_poses, current, stats
        assert pose_optimizer is not None  # both branches that set pose_params give it an optimiser
        pose_optimizer.zero_grad(set_to_none=True)  # the steps after the last pose step do not carry over
        refined = torch.cat([keyframe_poses[:1], *(p.matrices().detach() for p in pose_params)])
        return refined[:n_kf], refined[n_kf], stats

    def _persistent_pose(self, frame_id: int, c2w: torch.Tensor) -> PoseParameters:
        """The pose parameters of a frame in BA with persistent moments, made from c2w when it first joins.

        Later calls keep the parameters (their quaternion is not re-derived from the matrix, whose sign
        choice could flip it and so the moments); the loop's keyframe poses are exactly these matrices.
        """
        if frame_id not in self.persistent_poses:
            pose = PoseParameters(c2w)
            groups = pose.param_groups(self.config.mapping.lr_rot, self.config.mapping.lr_trans)
            if self.persistent_pose_optimizer is None:
                self.persistent_pose_optimizer = torch.optim.Adam(groups)
            else:
                for group in groups:
                    self.persistent_pose_optimizer.add_param_group(group)
            self.persistent_poses[frame_id] = pose
        return self.persistent_poses[frame_id]
