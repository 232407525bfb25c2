"""Mapping with given poses on the explicit hybrid encoding (the paper's section 4.2).

Per frame: allocate voxels from the back-projected depth, initialise the SDF prior of new voxels by
projective SDF, optimise the map over keyframes chosen by voxel coverage plus the current frame, and insert
the frame as a keyframe when its voxels overlap the last keyframe's too little. Rays are intersected with
the allocated voxels only (an octree walked level by level with slab tests) and sampled inside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from engine.config import ExplicitExperiment
from engine.data.sequence import Frame, Intrinsics, Sequence
from engine.fields.explicit import ExplicitField, ExplicitFieldConfig, ExplicitLossWeights, ExplicitMappingConfig
from engine.mesh.voxels import extract_voxel_mesh
from engine.render import Renderer, build_renderer
from engine.render.voxels import PAD_DEPTH, VoxelOctree, VoxelRender, sample_in_hits
from engine.mesh import Mesh
from engine.results import Stage
from engine.slam.keyframes import CoverageKeyframes, MappedFrame
from engine.slam.losses import explicit_loss
from engine.slam.runtime import Clock, finite_mean
from engine.slam.scene import world_rays
from engine.slam.system import StepReport, SystemContext
from engine.slam.tracker import check_loss


@dataclass
class FrameReport:
    """What mapping one frame did."""

    loss: float  # the last step's loss
    psnr: list[float]  # per step, of the batch colour (procedural)
    depth_l1_cm: list[float]  # per step, of the batch depth (procedural)
    keyframe: bool


class ExplicitMapper:
    """The explicit hybrid map and its per-frame mapping with given poses (the paper's section 4.2)."""

    def __init__(
        self,
        config: ExplicitFieldConfig,
        mapping: ExplicitMappingConfig,
        loss_weights: ExplicitLossWeights,
        renderer: Renderer,
        intrinsics: Intrinsics,
        bound: torch.Tensor,
        truncation: float,
        device: torch.device,
        seed: int,
        max_loss: float = math.inf,
    ) -> None:
        self.config = config
        self.mapping = mapping
        self.loss_weights = loss_weights
        self.renderer = renderer
        self.intrinsics = intrinsics
        self.truncation = truncation
        self.device = device
        self.max_loss = max_loss
        self.field = ExplicitField(config, bound, device)
        # fused: one kernel over the whole dense grid, whose millions of entries make the per-tensor loop slow
        groups = self.field.param_groups() + _renderer_groups(renderer, config.lr.decoder)
        self.optimiser = torch.optim.Adam(groups, fused=True)
        self.keyframes = CoverageKeyframes(
            self.mapping.keyframe_window, self.mapping.insert_ratio, self.mapping.max_keyframe_gap
        )
        self.directions = torch.as_tensor(intrinsics.camera_directions(), device=device).reshape(-1, 3)
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self.octree: VoxelOctree | None = None
        self.frames_mapped = 0

    def map_frame(self, index: int, rgb: torch.Tensor, depth: torch.Tensor, c2w: torch.Tensor) -> FrameReport:
        """Allocate, initialise the prior, optimise over keyframes + this frame, maybe insert it."""
        depth = torch.where((depth > 0.01) & (depth < self.mapping.max_depth_m), depth, torch.zeros_like(depth))
        flat_depth = depth.reshape(-1)
        pixels = torch.nonzero(flat_depth > 0).squeeze(1)
        origins, dirs = world_rays(c2w, self.directions[pixels])
        seen = self.field.voxels.allocate_from_points(
            origins + dirs * flat_depth[pixels, None], self.config.min_points, self.config.inflate_margin
        )
        self.field.initialise_prior(depth, c2w, self.intrinsics, self.truncation)
        self.octree = VoxelOctree(self.field.voxels)
        frame = MappedFrame(index, rgb.reshape(-1, 3), flat_depth, c2w, pixels, seen.cpu())
        first = self.frames_mapped == 0
        if first:
            self.keyframes.add(frame)
        targets = self.keyframes.select() + ([] if first else [frame])
        iters = self.mapping.first_iters if first else self.mapping.iters
        report = self._optimise(targets, iters, adaptive=self.mapping.adaptive_ending and not first)
        report.keyframe = first or self.keyframes.should_insert(frame)
        if report.keyframe and not first:
            self.keyframes.add(frame)
        self.frames_mapped += 1
        return report

    def _optimise(self, targets: list[MappedFrame], iters: int, adaptive: bool) -> FrameReport:
        report = FrameReport(math.nan, [], [], False)
        if not any(len(frame.pixels) for frame in targets):
            return report  # no valid depth to supervise with
        per_target = max(1, self.mapping.rays // len(targets))
        running_mean, above = 0.0, 0
        for step in range(iters):
            origins, dirs, target_rgb, target_depth = self._draw_rays(targets, per_target)
            out = self.render(origins, dirs)
            hit = out.hit  # only rays that reach an allocated voxel are supervised
            if not hit.any():
                break
            loss = explicit_loss(
                out.rgb[hit], out.depth[hit], out.sdf[hit], out.z[hit], out.valid[hit],
                target_rgb[hit], target_depth[hit], self.truncation, self.loss_weights,
            )  # fmt: skip
            value = loss.total.item()
            check_loss(value, self.max_loss, f"explicit mapping, step {step}")
            self.optimiser.zero_grad(set_to_none=True)
            loss.total.backward()
            self.optimiser.step()
            report.loss = value
            report.psnr.append(-10.0 * math.log10(max(float(loss.rgb_mse), 1e-12)))
            report.depth_l1_cm.append(100.0 * float(loss.depth_l1))
            # adaptive ending (H2-Mapping's): stop after two steps in a row above the running mean
            running_mean += (value - running_mean) / (step + 1)
            above = above + 1 if value > running_mean else 0
            if adaptive and above >= 2:
                break
        return report

    def _draw_rays(self, targets: list[MappedFrame], per_target: int):
        """World rays, colours and depths of `per_target` valid-depth pixels (with replacement) per target."""
        origins, dirs, rgbs, depths = [], [], [], []
        for frame in targets:
            if len(frame.pixels) == 0:
                continue
            draw = torch.randint(len(frame.pixels), (per_target,), generator=self.generator).to(self.device)
            pick = frame.pixels[draw]
            o, d = world_rays(frame.c2w, self.directions[pick])
            origins.append(o)
            dirs.append(d)
            rgbs.append(frame.rgb[pick])
            depths.append(frame.depth[pick])
        return torch.cat(origins), torch.cat(dirs), torch.cat(rgbs), torch.cat(depths)

    def render(self, origins: torch.Tensor, dirs: torch.Tensor, jitter: bool = True) -> VoxelRender:
        """Colour and depth of world rays from samples inside the allocated voxels."""
        assert self.octree is not None, "render after the first mapped frame, which builds the octree"
        hits = self.octree.intersect(origins, dirs, self.mapping.max_hits, self.mapping.max_depth_m)
        samples = sample_in_hits(hits, self.mapping.step_m, self.generator if jitter else None)
        valid = samples.valid
        points = origins[:, None, :] + samples.z[..., None] * dirs[:, None, :]
        sdf_valid, rgb_valid = self.field(points[valid], samples.voxel[valid])
        # padding: s = 1 (free space), colour 0, far depth, as the reference implementation pads
        sdf = torch.ones(valid.shape, device=self.device).masked_scatter(valid, sdf_valid)
        rgb = torch.zeros(valid.shape + (3,), device=self.device).masked_scatter(valid[..., None], rgb_valid)
        z = torch.where(valid, samples.z, torch.full_like(samples.z, PAD_DEPTH))
        weights = self.renderer.weights(sdf, z, truncation=self.truncation) * valid
        return VoxelRender((weights[..., None] * rgb).sum(1), (weights * z).sum(1), sdf, z, valid, valid.any(dim=1))

    @torch.no_grad()
    def render_image(self, c2w: torch.Tensor, chunk: int = 16_384) -> tuple[torch.Tensor, torch.Tensor]:
        """Full-frame colour [H, W, 3] and depth [H, W]; pixels whose ray meets no voxel stay 0."""
        h, w = self.intrinsics.height, self.intrinsics.width
        rgb = torch.zeros(h * w, 3, device=self.device)
        depth = torch.zeros(h * w, device=self.device)
        for start in range(0, h * w, chunk):
            rows = torch.arange(start, min(start + chunk, h * w), device=self.device)
            origins, dirs = world_rays(c2w, self.directions[rows])
            out = self.render(origins, dirs, jitter=False)
            rgb[rows[out.hit]], depth[rows[out.hit]] = out.rgb[out.hit], out.depth[out.hit]
        return rgb.reshape(h, w, 3), depth.reshape(h, w)

    def mesh(self) -> Mesh:
        """The per-voxel marching-cubes mesh of the current map."""
        return extract_voxel_mesh(self.field, self.mapping.mesh_samples)

    def model_mb(self) -> float:
        """Size of every optimised tensor in MiB (the prior table at its full capacity)."""
        tensors = [p for group in self.optimiser.param_groups for p in group["params"]]
        return sum(p.numel() * p.element_size() for p in tensors) / 2**20


def _renderer_groups(renderer: torch.nn.Module, lr: float) -> list[dict]:
    """A learnable G (beta) is optimised with the decoder's rate."""
    params = [p for p in renderer.parameters() if p.requires_grad]
    return [{"params": params, "lr": lr, "name": "renderer"}] if params else []


class ExplicitSystem:
    """The explicit hybrid encoding as a SLAM system (engine.slam.system.SlamSystem): it maps every frame
    with its given pose (the paper's section 4.2) and never tracks; the trajectory is the given one."""

    def __init__(
        self, config: ExplicitExperiment, sequence: Sequence, ctx: SystemContext, device: torch.device, clock: Clock
    ) -> None:
        if ctx.given_c2w is None:  # the config validator refuses poses.source track; this guards the contract
            raise ValueError("the explicit system maps with given poses only")
        self.ctx, self.device, self.clock = ctx, device, clock
        self.given_c2w: np.ndarray = ctx.given_c2w
        self.mapper = ExplicitMapper(
            config.field,
            config.mapping,
            config.loss,
            build_renderer(config.renderer).to(device),
            sequence.intrinsics,
            torch.as_tensor(ctx.bound, dtype=torch.float32),
            config.truncation_m,
            device,
            config.seed,
            config.divergence.max_loss,
        )
        self.tracking_ms: list[float] = []
        self.mapping_ms: list[float] = []  # the wall time of each frame's whole step
        self.keyframe_positions: list[int] = []
        self.psnr_curve: list[float] = []
        self.depth_curve: list[float] = []

    def first_frame(self, frame: Frame) -> StepReport:
        return self.step(0, frame)

    def step(self, position: int, frame: Frame) -> StepReport:
        """Allocation, prior, optimisation and the keyframe test of one frame at its given pose."""
        begin = self.clock.now()
        report = self.mapper.map_frame(
            frame.index,
            torch.as_tensor(frame.rgb, dtype=torch.float32, device=self.device),
            torch.as_tensor(frame.depth, dtype=torch.float32, device=self.device),
            torch.as_tensor(self.given_c2w[position], dtype=torch.float32, device=self.device),
        )
        self.mapping_ms.append(1000.0 * (self.clock.now() - begin))
        self.psnr_curve += report.psnr
        self.depth_curve += report.depth_l1_cm
        if report.keyframe:
            self.keyframe_positions.append(position)
        return StepReport(report.loss, Stage.MAPPING)

    def estimates(self, done: int) -> np.ndarray:
        return self.given_c2w[:done]

    def finish(self, done: int) -> tuple[np.ndarray, np.ndarray]:
        voxels = self.mapper.field.voxels
        self.ctx.log.append(
            f"{len(voxels)} voxels, {voxels.num_vertices} vertices, {len(self.keyframe_positions)} keyframes"
        )
        trajectory = np.asarray(self.given_c2w[:done], dtype=np.float64)
        return trajectory, trajectory.copy()

    def render(self, c2w: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rgb, rendered = self.mapper.render_image(torch.as_tensor(c2w, dtype=torch.float32, device=self.device))
        return rgb.cpu().numpy(), rendered.cpu().numpy()

    def mesh(self) -> Mesh | None:
        if not all(torch.isfinite(p).all() for group in self.mapper.optimiser.param_groups for p in group["params"]):
            self.ctx.log.append("no mesh: the map parameters are not finite")
            return None
        return self.mapper.mesh()

    def size_mb(self) -> float:
        return self.mapper.model_mb()

    def procedural(self) -> dict[str, float]:
        return {"psnr": finite_mean(self.psnr_curve), "depth_l1_cm": finite_mean(self.depth_curve)}

    def curves(self) -> dict[str, list[float]]:
        return {"psnr": self.psnr_curve, "depth_l1_cm": self.depth_curve}
