"""Mapping with given poses on the explicit hybrid encoding (engine-spec section 14).

Per frame: allocate voxels from the back-projected depth, initialise the SDF prior of new voxels by
projective SDF, optimise the map over keyframes chosen by voxel coverage plus the current frame, and insert
the frame as a keyframe when its voxels overlap the last keyframe's too little. Rays are intersected with
the allocated voxels only (an octree walked level by level with slab tests) and sampled inside them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from engine.config import ExperimentConfig
from engine.data.sequence import Intrinsics, Sequence
from engine.fields.explicit import ExplicitField, ExplicitFieldConfig, ExplicitLossWeights, SparseVoxels, morton_encode
from engine.metrics.image import depth_l1_cm, psnr
from engine.metrics.trajectory import ate
from engine.render import build_renderer
from engine.results import Mesh, Progress, SequenceResult
from engine.slam.bounds import scene_bound
from engine.slam.loop import Clock, finite_mean, given_poses, peak_memory_mb, resolve_device, seed_everything
from engine.slam.scene import world_rays
from engine.slam.tracker import Diverged, check_loss


@dataclass
class VoxelHits:
    """The allocated voxels each ray passes through, nearest first; padded with voxel -1."""

    t_in: torch.Tensor  # [R, H] entry parameter (z-depth for |z|=1 camera rays)
    t_out: torch.Tensor  # [R, H] exit parameter
    voxel: torch.Tensor  # [R, H] voxel id, -1 = padding

    @property
    def valid(self) -> torch.Tensor:
        return self.voxel >= 0


def _slab(origins: torch.Tensor, inv_dirs: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor):
    """Entry and exit parameters (t >= 0) of rays [P,3] through boxes [P,3]; hit where t_out > t_in."""
    t0 = (lo - origins) * inv_dirs
    t1 = (hi - origins) * inv_dirs
    t_in = torch.minimum(t0, t1).amax(dim=1).clamp_min(0.0)
    t_out = torch.maximum(t0, t1).amin(dim=1)
    return t_in, t_out


class VoxelOctree:
    """The allocated voxels grouped into octree levels for ray traversal.

    Level 0 holds the voxels sorted by Morton code; a node of level l + 1 is the set of level-l nodes that
    share their Morton code shifted by 3 bits, so its children are a contiguous run of level l. Rays are
    tested against all top nodes and descend only into the children of the nodes they hit.
    """

    def __init__(self, voxels: SparseVoxels, top_nodes: int = 8) -> None:
        self.voxel_size = voxels.voxel_size
        codes = morton_encode(voxels.coords)
        order = torch.argsort(codes)
        self.leaf_voxel = order  # level-0 node -> voxel id
        self.levels_coords = [voxels.coords[order]]  # per level: node coords [N_l, 3] in units of 2^l voxels
        self.levels_children = [None]  # per level l >= 1: CSR offsets [N_l + 1] into level l - 1
        level_codes = codes[order]
        while len(level_codes) > top_nodes:
            parent_codes, counts = torch.unique_consecutive(level_codes >> 3, return_counts=True)
            offsets = torch.zeros(len(counts) + 1, dtype=torch.int64, device=codes.device)
            offsets[1:] = torch.cumsum(counts, 0)
            self.levels_coords.append(self.levels_coords[-1][offsets[:-1]] >> 1)
            self.levels_children.append(offsets)
            level_codes = parent_codes

    def intersect(self, origins: torch.Tensor, dirs: torch.Tensor, max_hits: int, max_t: float) -> VoxelHits:
        """The first `max_hits` allocated voxels along each ray [R,3], with entry t <= max_t."""
        rays = len(origins)
        device = origins.device
        inv_dirs = 1.0 / torch.where(dirs.abs() < 1e-12, torch.full_like(dirs, 1e-12), dirs)
        top = len(self.levels_coords) - 1
        ray = torch.arange(rays, device=device).repeat_interleave(len(self.levels_coords[top]))
        node = torch.arange(len(self.levels_coords[top]), device=device).repeat(rays)
        for level in range(top, -1, -1):
            size = self.voxel_size * (1 << level)
            lo = self.levels_coords[level][node].to(origins.dtype) * size
            t_in, t_out = _slab(origins[ray], inv_dirs[ray], lo, lo + size)
            hit = (t_out > t_in) & (t_in <= max_t)
            ray, node, t_in, t_out = ray[hit], node[hit], t_in[hit], t_out[hit]
            if level > 0:
                offsets = self.levels_children[level]
                counts = offsets[node + 1] - offsets[node]
                first = offsets[node].repeat_interleave(counts)
                ray = ray.repeat_interleave(counts)
                run_start = torch.cumsum(counts, 0) - counts
                node = first + torch.arange(len(first), device=device) - run_start.repeat_interleave(counts)
        return _nearest_hits(rays, ray, self.leaf_voxel[node], t_in, t_out, max_hits)


def _nearest_hits(rays: int, ray, voxel, t_in, t_out, max_hits: int) -> VoxelHits:
    """Pack (ray, voxel, t_in, t_out) hit rows into [rays, max_hits] tensors, nearest entry first."""
    order = torch.argsort(t_in)
    order = order[torch.argsort(ray[order], stable=True)]
    ray, voxel, t_in, t_out = ray[order], voxel[order], t_in[order], t_out[order]
    counts = torch.bincount(ray, minlength=rays)
    rank = torch.arange(len(ray), device=ray.device) - (torch.cumsum(counts, 0) - counts)[ray]
    keep = rank < max_hits
    shape = (rays, max_hits)
    out_in = torch.zeros(shape, dtype=t_in.dtype, device=ray.device)
    out_out = torch.zeros(shape, dtype=t_in.dtype, device=ray.device)
    out_voxel = torch.full(shape, -1, dtype=torch.int64, device=ray.device)
    out_in[ray[keep], rank[keep]] = t_in[keep]
    out_out[ray[keep], rank[keep]] = t_out[keep]
    out_voxel[ray[keep], rank[keep]] = voxel[keep]
    return VoxelHits(out_in, out_out, out_voxel)


@dataclass
class VoxelSamples:
    """Sample depths inside the hit voxels of each ray; padded where `valid` is False."""

    z: torch.Tensor  # [R, S] z-depth along the ray, increasing
    voxel: torch.Tensor  # [R, S] the voxel each sample lies in, -1 = padding
    valid: torch.Tensor  # [R, S] bool


def sample_in_hits(hits: VoxelHits, step: float, generator: torch.Generator | None = None) -> VoxelSamples:
    """Stratified samples, about one per `step` of t inside allocated voxels (spec 14.4).

    t is the ray parameter: z-depth for the |z| = 1 camera rays, as in the reference (1 cm steps).

    The hit segments of a ray are laid end to end; its total length L gets ceil(L / step) strata, each
    with one uniform draw (the stratum centre when generator is None), mapped back into its segment.
    No sample falls outside the allocated voxels.
    """
    length = torch.where(hits.valid, hits.t_out - hits.t_in, torch.zeros_like(hits.t_in))
    cum = torch.cumsum(length, dim=1)
    total = cum[:, -1]
    steps = torch.ceil(total / step).to(torch.int64)
    count = int(steps.max()) if len(steps) else 0
    k = torch.arange(count, device=total.device, dtype=total.dtype).expand(len(total), count)
    if generator is None:
        offset = torch.full_like(k, 0.5)
    else:
        offset = torch.rand(k.shape, generator=generator, device=generator.device).to(k)
    valid = k < steps[:, None]
    along = (k + offset) * (total / steps.clamp_min(1))[:, None]  # position on the laid-out segments
    segment = torch.searchsorted(cum, along, right=True).clamp(max=cum.shape[1] - 1)
    start = (cum - length).gather(1, segment)
    z = hits.t_in.gather(1, segment) + (along - start)
    voxel = torch.where(valid, hits.voxel.gather(1, segment), torch.full_like(segment, -1))
    return VoxelSamples(z, voxel, valid)


@dataclass
class ExplicitLoss:
    total: torch.Tensor  # scalar, differentiable
    rgb_l1: torch.Tensor
    depth_l1: torch.Tensor  # metres
    fs: torch.Tensor
    sdf: torch.Tensor
    rgb_mse: torch.Tensor  # for the procedural PSNR (not optimised)


def explicit_loss(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    sdf: torch.Tensor,
    z: torch.Tensor,
    valid: torch.Tensor,
    target_rgb: torch.Tensor,
    target_depth: torch.Tensor,
    truncation: float,
    weights: ExplicitLossWeights,
) -> ExplicitLoss:
    """The H2-Mapping criterion of the explicit system (spec 14.5) over rays with valid depth.

    L = w_rgb mean|c^ - c| + w_d mean|d^ - d| + w_fs (1 - n_fs/n) mean((s - 1)^2 [z < d - T])
        + w_sdf (1 - n_sdf/n) mean((z + s T - d)^2 [|z - d| <= T]),
    the sample means taken over the real (non-padding) samples. The (1 - n_x/n) factors balance the two
    SDF terms by how few samples each has. Protocol choice: the reference divides by every padded slot,
    which makes the weights depend on the longest ray in the batch.
    """
    d = target_depth[:, None]
    free = valid & (z < d - truncation)
    near = valid & ((z - d).abs() <= truncation)
    n_free, n_near = free.sum(), near.sum()
    n = (n_free + n_near).clamp_min(1)
    slots = valid.sum().clamp_min(1)
    fs = torch.where(free, (sdf - 1.0) ** 2, torch.zeros_like(sdf)).sum() / slots
    sdf_term = torch.where(near, (z + sdf * truncation - d) ** 2, torch.zeros_like(sdf)).sum() / slots
    rgb_l1 = (rgb - target_rgb).abs().mean()
    depth_l1 = (depth - target_depth).abs().mean()
    total = (
        weights.rgb * rgb_l1
        + weights.depth * depth_l1
        + weights.fs * (1 - n_free / n) * fs
        + weights.sdf * (1 - n_near / n) * sdf_term
    )
    with torch.no_grad():
        rgb_mse = ((rgb - target_rgb) ** 2).mean()
    return ExplicitLoss(total, rgb_l1, depth_l1.detach(), fs, sdf_term, rgb_mse)


@dataclass
class MappedFrame:
    """A frame kept for optimisation: its images, pose, valid pixels and the voxels it saw."""

    index: int
    rgb: torch.Tensor  # [H, W, 3]
    depth: torch.Tensor  # [H, W] metres, 0 where invalid
    c2w: torch.Tensor  # [4, 4]
    pixels: torch.Tensor  # [P] flat indices of the pixels with valid depth
    voxels: torch.Tensor  # [K] sorted ids (CPU) of the voxels its depth allocated or touched


class CoverageKeyframes:
    """Keyframes and their selection by voxel coverage (spec 14.1.6, 14.5).

    Selection is greedy max coverage: the keyframe seeing the most voxels not optimised recently goes
    first; its voxels are then marked covered. When all are covered, everything but the last pick's
    voxels becomes uncovered again. The coverage state persists across frames.
    """

    def __init__(self, window: int, insert_ratio: float, max_gap: int) -> None:
        self.window = window
        self.insert_ratio = insert_ratio
        self.max_gap = max_gap
        self.frames: list[MappedFrame] = []
        self.uncovered = torch.zeros(0, dtype=torch.bool)
        self.last_pick = 0

    def __len__(self) -> int:
        return len(self.frames)

    def add(self, frame: MappedFrame) -> None:
        self.frames.append(frame)
        self._grow(int(frame.voxels.max()) + 1 if len(frame.voxels) else 0)
        self.uncovered[frame.voxels] = True

    def _grow(self, size: int) -> None:
        if size > len(self.uncovered):
            self.uncovered = torch.cat([self.uncovered, torch.zeros(size - len(self.uncovered), dtype=torch.bool)])

    def overlap_with_last(self, voxels: torch.Tensor) -> float:
        """|V ∩ V_last| / |V ∪ V_last| of sorted voxel id sets."""
        last = self.frames[-1].voxels
        both = torch.cat([voxels, last])
        union = len(torch.unique(both))
        return (len(voxels) + len(last) - union) / max(union, 1)

    def should_insert(self, frame: MappedFrame) -> bool:
        """A frame becomes a keyframe when it sees new enough space or the last keyframe is too old."""
        too_old = frame.index - self.frames[-1].index > self.max_gap
        return too_old or self.overlap_with_last(frame.voxels) < self.insert_ratio

    def select(self) -> list[MappedFrame]:
        """All keyframes while they fit the window, else `window` of them by greedy max coverage."""
        if len(self.frames) <= self.window:
            return list(self.frames)
        chosen: list[int] = []
        for _ in range(self.window):
            scores = self._scores(chosen)
            if max(scores) <= 0:
                for frame in self.frames:
                    self.uncovered[frame.voxels] = True
                self.uncovered[self.frames[self.last_pick].voxels] = False
                scores = self._scores(chosen)
            self.last_pick = max(range(len(scores)), key=scores.__getitem__)
            chosen.append(self.last_pick)
            self.uncovered[self.frames[self.last_pick].voxels] = False
        return [self.frames[i] for i in chosen]

    def _scores(self, chosen: list[int]) -> list[int]:
        return [
            -1 if i in chosen else int(self.uncovered[frame.voxels].sum()) for i, frame in enumerate(self.frames)
        ]


@torch.no_grad()
def extract_voxel_mesh(field: ExplicitField, samples: int = 8, chunk: int = 262_144) -> Mesh:
    """Marching cubes inside every allocated voxel (spec 14.6), the pieces joined into one mesh.

    Each voxel's SDF is sampled on a samples^3 lattice spanning the voxel, faces included; voxels
    without a sign change are skipped. The lattices of all voxels form one global lattice, and every
    global lattice point is evaluated once, so neighbouring voxels see bit-identical values on their
    shared face, marching cubes puts identical vertices there, and those are merged exactly (the
    reference keeps them duplicated). Vertex colours come from the colour head at the vertex.
    """
    from skimage.measure import marching_cubes

    voxels = field.voxels
    device = field.prior.device
    cells = samples - 1  # lattice cells per voxel edge
    if len(voxels) == 0:
        return _empty_mesh()
    axis = torch.arange(samples, device=device)
    local = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)  # [s^3, 3]
    lattice = voxels.coords[:, None, :] * cells + local  # [V, s^3, 3] global lattice indices
    lowest = lattice.reshape(-1, 3).amin(0)
    span = lattice.reshape(-1, 3).amax(0) - lowest + 1
    relative = (lattice - lowest).reshape(-1, 3)
    keys = (relative[:, 0] * span[1] + relative[:, 1]) * span[2] + relative[:, 2]
    unique, inverse = torch.unique(keys, return_inverse=True)
    owner = torch.empty(len(unique), dtype=torch.int64, device=device)
    owner[inverse] = torch.arange(len(voxels), device=device).repeat_interleave(len(local))  # any owner will do
    points = (torch.stack([unique // (span[1] * span[2]), unique // span[2] % span[1], unique % span[2]], -1) + lowest)
    points = points.to(torch.float32) * (voxels.voxel_size / cells)
    values = torch.cat([field(points[i : i + chunk], owner[i : i + chunk])[0] for i in range(0, len(points), chunk)])
    sdf = values[inverse].reshape(len(voxels), samples, samples, samples)

    crossing = torch.nonzero((sdf.amin((1, 2, 3)) < 0) & (sdf.amax((1, 2, 3)) > 0)).squeeze(1)
    pieces, faces, owners, offset = [], [], [], 0
    for grid, coord, voxel in zip(sdf[crossing].cpu().numpy(), voxels.coords[crossing].cpu().numpy(), crossing.tolist()):
        verts, tris, _, _ = marching_cubes(grid, level=0.0)
        pieces.append(coord * cells + verts.astype(np.float64))  # global lattice units: exact on shared faces
        faces.append(tris + offset)
        owners.append(np.full(len(verts), voxel))
        offset += len(verts)
    if not pieces:
        return _empty_mesh()
    merged, first, inverse_np = np.unique(np.concatenate(pieces), axis=0, return_index=True, return_inverse=True)
    faces = inverse_np.reshape(-1)[np.concatenate(faces)]
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    vertices = merged * (voxels.voxel_size / cells)
    owners = torch.as_tensor(np.concatenate(owners)[first], device=device)
    corners = torch.as_tensor(vertices, dtype=torch.float32, device=device)
    colours = torch.cat([field(corners[i : i + chunk], owners[i : i + chunk])[1] for i in range(0, len(corners), chunk)])
    return Mesh(vertices, faces.astype(np.int64), colours.cpu().numpy().astype(np.float64))


def _empty_mesh() -> Mesh:
    return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)))


@dataclass
class FrameReport:
    """What mapping one frame did."""

    loss: float  # the last step's loss
    psnr: list[float]  # per step, of the batch colour (procedural)
    depth_l1_cm: list[float]  # per step, of the batch depth (procedural)
    keyframe: bool


class ExplicitMapper:
    """The explicit hybrid map and its per-frame mapping with given poses (spec 14.1)."""

    def __init__(
        self,
        config: ExplicitFieldConfig,
        renderer: torch.nn.Module,
        intrinsics: Intrinsics,
        bound: torch.Tensor,
        truncation: float,
        device: torch.device,
        seed: int,
        max_loss: float = math.inf,
    ) -> None:
        self.config = config
        self.mapping = config.mapping
        self.renderer = renderer
        self.intrinsics = intrinsics
        self.truncation = truncation
        self.device = device
        self.max_loss = max_loss
        self.field = ExplicitField(config, bound, device)
        # fused: one kernel over the whole dense grid (a 10M-entry table costs 6x less than the per-tensor loop)
        groups = self.field.param_groups() + _renderer_groups(renderer, config.lr.decoder)
        self.optimiser = torch.optim.Adam(groups, fused=True)
        self.keyframes = CoverageKeyframes(self.mapping.keyframe_window, self.mapping.insert_ratio, self.mapping.max_keyframe_gap)
        self.directions = torch.as_tensor(intrinsics.camera_directions(), device=device).reshape(-1, 3)
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self.octree: VoxelOctree | None = None
        self.frames_mapped = 0

    def map_frame(self, index: int, rgb: torch.Tensor, depth: torch.Tensor, c2w: torch.Tensor) -> FrameReport:
        """Allocate, initialise the prior, optimise over keyframes + this frame, maybe insert it (spec 14.1)."""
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
                target_rgb[hit], target_depth[hit], self.truncation, self.mapping.loss,
            )  # fmt: skip
            value = loss.total.item()
            check_loss(value, self.max_loss, f"explicit mapping, step {step}")
            self.optimiser.zero_grad(set_to_none=True)
            loss.total.backward()
            self.optimiser.step()
            report.loss = value
            report.psnr.append(-10.0 * math.log10(max(float(loss.rgb_mse), 1e-12)))
            report.depth_l1_cm.append(100.0 * float(loss.depth_l1))
            # adaptive ending (spec 14.5): stop after two steps in a row above the running mean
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

    def render(self, origins: torch.Tensor, dirs: torch.Tensor, jitter: bool = True) -> "VoxelRender":
        """Colour and depth of world rays from samples inside the allocated voxels (spec 14.4)."""
        hits = self.octree.intersect(origins, dirs, self.mapping.max_hits, self.mapping.max_depth_m)
        samples = sample_in_hits(hits, self.mapping.step_m, self.generator if jitter else None)
        valid = samples.valid
        points = origins[:, None, :] + samples.z[..., None] * dirs[:, None, :]
        sdf_valid, rgb_valid = self.field(points[valid], samples.voxel[valid])
        # padding: s = 1 (free space), colour 0, far depth, as the reference pads
        sdf = torch.ones(valid.shape, device=self.device).masked_scatter(valid, sdf_valid)
        rgb = torch.zeros(valid.shape + (3,), device=self.device).masked_scatter(valid[..., None], rgb_valid)
        z = torch.where(valid, samples.z, torch.full_like(samples.z, PAD_DEPTH))
        weights = self.renderer.weights(sdf, z, truncation=self.truncation) * valid
        return VoxelRender(
            (weights[..., None] * rgb).sum(1), (weights * z).sum(1), sdf, z, valid, valid.any(dim=1)
        )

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


@dataclass
class VoxelRender:
    rgb: torch.Tensor  # [R, 3]
    depth: torch.Tensor  # [R]
    sdf: torch.Tensor  # [R, S] truncation units, 1 at padding
    z: torch.Tensor  # [R, S]
    valid: torch.Tensor  # [R, S] real samples
    hit: torch.Tensor  # [R] the ray has at least one sample


PAD_DEPTH = 10.0  # depth given to padding samples (the reference's value)


def _renderer_groups(renderer: torch.nn.Module, lr: float) -> list[dict]:
    """A learnable G (beta) is optimised with the decoder's rate."""
    params = [p for p in renderer.parameters() if p.requires_grad]
    return [{"params": params, "lr": lr, "name": "renderer"}] if params else []


def map_sequence(
    config: ExperimentConfig,
    sequence: Sequence,
    on_progress: Callable[[Progress], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> SequenceResult:
    """Map a sequence with given poses on the explicit hybrid encoding; the result is shaped as run_sequence's.

    Every frame with a given pose is mapped (spec 14.1); the trajectory is the given one, unchanged.
    `mapping_ms` is the wall time of each frame's whole step (allocation, prior, optimisation, keyframe
    test), `tracking_ms` stays empty. Procedural PSNR / Depth L1 are means over all optimisation steps.
    """
    device = resolve_device(config.device)
    clock = Clock(device)
    frames, poses = given_poses(config, sequence)
    if config.max_frames is not None:
        frames, poses = frames[: config.max_frames], poses[: config.max_frames]
    bound, where = scene_bound(sequence, config.bound, frames, poses)
    log = [f"scene bound ({where}): " + ", ".join(f"[{lo:.2f}, {hi:.2f}]" for lo, hi in bound)]
    seed_everything(config.seed)
    mapper = ExplicitMapper(
        config.field,
        build_renderer(config.renderer).to(device),
        sequence.intrinsics,
        torch.as_tensor(bound, dtype=torch.float32),
        config.truncation_m,
        device,
        config.seed,
        config.divergence.max_loss,
    )
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    start = clock.now()
    status, error, done = "succeeded", None, 0
    psnr_curve: list[float] = []
    depth_curve: list[float] = []
    losses: list[float] = []
    mapping_ms: list[float] = []
    keyframes: list[int] = []
    try:
        for position, index in enumerate(frames):
            if position > 0 and should_stop is not None and should_stop():
                status = "cancelled"
                log.append(f"cancelled before frame {index}")
                break
            frame = sequence.frame(int(index))
            begin = clock.now()
            report = mapper.map_frame(
                int(index),
                torch.as_tensor(frame.rgb, dtype=torch.float32, device=device),
                torch.as_tensor(frame.depth, dtype=torch.float32, device=device),
                torch.as_tensor(poses[position], dtype=torch.float32, device=device),
            )
            mapping_ms.append(1000.0 * (clock.now() - begin))
            done = position + 1
            psnr_curve += report.psnr
            depth_curve += report.depth_l1_cm
            losses.append(report.loss)
            if report.keyframe:
                keyframes.append(int(index))
            if on_progress is not None:
                on_progress(Progress(position, len(frames), report.loss, _running_ate_cm(sequence, frames[:done], poses[:done]), "mapping"))
    except Diverged as exc:
        status, error = "diverged", str(exc)
        log.append(f"diverged: {exc}")
    log.append(f"{len(mapper.field.voxels)} voxels, {mapper.field.voxels.num_vertices} vertices, {len(keyframes)} keyframes")
    mesh = mapper.mesh() if done and status != "diverged" else None
    heldout = _heldout(mapper, sequence, frames[:done], poses[:done], keyframes, config.heldout_frames, log) if mesh else {}
    trajectory = np.asarray(poses[:done], dtype=np.float64)
    return SequenceResult(
        sequence=sequence.name,
        status=status,
        error=error,
        frame_indices=np.asarray(frames[:done]).copy(),
        trajectory=trajectory,
        raw_trajectory=trajectory.copy(),
        keyframes=keyframes,
        mesh=mesh,
        procedural={"psnr": finite_mean(psnr_curve), "depth_l1_cm": finite_mean(depth_curve)},
        heldout=heldout,
        curves={"psnr": psnr_curve, "depth_l1_cm": depth_curve, "loss": losses},
        tracking_ms=[],
        mapping_ms=mapping_ms,
        total_s=clock.now() - start,
        model_mb=mapper.model_mb(),
        peak_memory_mb=peak_memory_mb(device),
        bound=bound,
        config=config.model_dump(mode="json"),
        log=log,
    )


def _running_ate_cm(sequence: Sequence, frames: np.ndarray, poses: np.ndarray) -> float | None:
    """ATE of the given poses against the ground truth so far (0 with poses.source gt)."""
    gt = sequence.gt_poses[frames]
    usable = np.isfinite(gt).all(axis=(1, 2))
    return ate(poses[usable], gt[usable]).rmse_cm if usable.sum() >= 3 else None


def _heldout(mapper: ExplicitMapper, sequence: Sequence, frames, poses, keyframes: list[int], count: int, log: list[str]) -> dict[str, float]:
    """Full-frame PSNR / Depth L1 of evenly spread non-keyframes (the loop's held-out protocol)."""
    candidates = [p for p, index in enumerate(frames) if int(index) not in set(keyframes)]
    count = min(count, len(candidates))
    if count == 0:
        return {}
    picked = list(dict.fromkeys(candidates[int(i)] for i in np.linspace(0, len(candidates) - 1, count).round()))
    colour, depth = [], []
    for position in picked:
        frame = sequence.frame(int(frames[position]))
        rgb, rendered = mapper.render_image(torch.as_tensor(poses[position], dtype=torch.float32, device=mapper.device))
        colour.append(psnr(rgb, frame.rgb))
        if (frame.depth > 0).any():
            depth.append(depth_l1_cm(rendered, frame.depth))
    log.append(f"held-out frames: {[int(frames[p]) for p in picked]}")
    return {"psnr": finite_mean(colour), "depth_l1_cm": finite_mean(depth)}
