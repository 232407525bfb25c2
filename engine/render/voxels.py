"""Rays through the explicit system's sparse voxels: octree traversal and sampling inside the hits.

The explicit hybrid encoding (the paper's section 4.2) samples a ray only where it crosses allocated voxels:
an octree walked level by level with slab tests finds the nearest voxels of each ray, and samples are
spaced evenly inside them. Pure functions over tensors, as the other samplers.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from engine.fields.explicit import SparseVoxels, morton_encode

PAD_DEPTH = 10.0  # depth given to padding samples (the reference implementation's value)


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
        # per level l >= 1: CSR offsets [N_l + 1] into level l - 1 (level 0, the voxels, has no children)
        self.levels_children: list[torch.Tensor | None] = [None]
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
                assert offsets is not None  # every level above 0 has its offsets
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
    """Stratified samples, about one per `step` of t inside allocated voxels.

    t is the ray parameter: z-depth for the |z| = 1 camera rays, as in the reference implementation
    (1 cm steps).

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
class VoxelRender:
    rgb: torch.Tensor  # [R, 3]
    depth: torch.Tensor  # [R]
    sdf: torch.Tensor  # [R, S] truncation units, 1 at padding
    z: torch.Tensor  # [R, S]
    valid: torch.Tensor  # [R, S] real samples
    hit: torch.Tensor  # [R] the ray has at least one sample
