"""Explicit hybrid encoding (paper section 4.2, Explicit Hybrid Encoding; docs/protocol.md, "The explicit
hybrid encoding").

A sparse set of 10 cm voxels allocated from back-projected depth holds a learnable SDF prior at its
vertices (initialised by projective SDF); one fine dense feature grid (2 cm) decoded by a small MLP adds
an SDF residual and gives the colour:

    s(p) = MLP_sdf([f(p), p_hat]) + prior(p)        (truncation units, metric SDF = s * T)
    c(p) = sigmoid(MLP_rgb([p_hat, f(p)]))

The reference implementation keeps the voxels in a C++ octree; here two torch hash maps (sorted Morton
codes + searchsorted) map integer voxel and vertex coordinates to ids. Morton order also groups the
children of an octree node contiguously, which the ray-voxel intersection in engine/slam/explicit.py
relies on.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import Field
from torch import nn

from engine.data.sequence import Intrinsics
from engine.fields.dense import DenseGrid
from engine.strict import StrictModel

# 21 bits per axis in a 63-bit Morton code; coordinates are shifted by half the range so negatives fit
COORD_BITS = 21
COORD_OFFSET = 1 << (COORD_BITS - 1)
CORNERS = torch.tensor([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=torch.int64)


class ExplicitLearningRates(StrictModel):
    """Adam learning rates of the explicit field (the reference implementation: 0.01 for the decoder+grid
    and the prior)."""

    grid: float = Field(0.01, gt=0, le=1.0, description="fine dense feature grid")
    decoder: float = Field(0.01, gt=0, le=1.0, description="SDF-residual and colour MLPs")
    prior: float = Field(0.01, gt=0, le=1.0, description="per-vertex SDF prior")


class ExplicitLossWeights(StrictModel):
    """Weights of the H2-Mapping criterion the explicit system optimises (the reference implementation's
    ScanNet configuration; docs/protocol.md, "loss normalisation")."""

    rgb: float = Field(5.0, ge=0, le=1e6, description="colour L1")
    depth: float = Field(1.0, ge=0, le=1e6, description="rendered depth L1")
    sdf: float = Field(50_000.0, ge=0, le=1e9, description="SDF error (z + s T - d)^2 within T of the surface")
    fs: float = Field(10.0, ge=0, le=1e6, description="free space (s - 1)^2 in front of the surface")


class ExplicitMappingConfig(StrictModel):
    """Per-frame mapping of the explicit system with given poses (the reference implementation's ScanNet
    values; docs/protocol.md, "iterations, keyframes")."""

    iters: int = Field(10, ge=1, le=10_000, description="optimisation steps per frame")
    first_iters: int = Field(100, ge=1, le=100_000, description="optimisation steps on the first frame")
    rays: int = Field(2048, ge=1, le=1_000_000, description="rays per step, split evenly over the target frames")
    keyframe_window: int = Field(10, ge=1, le=1000, description="keyframes optimised with the current frame")
    insert_ratio: float = Field(
        0.55,
        gt=0,
        le=1.0,
        description="a frame becomes a keyframe when its voxels' IoU with the last keyframe's is below this",
    )
    max_keyframe_gap: int = Field(100, ge=1, description="frames after which a keyframe is inserted anyway")
    step_m: float = Field(0.01, gt=0, le=1.0, description="sample spacing inside the voxels (m)")
    max_hits: int = Field(10, ge=1, le=1000, description="nearest voxels a ray is sampled in")
    max_depth_m: float = Field(10.0, gt=0, description="depth beyond this is invalid")
    adaptive_ending: bool = Field(True, description="stop after 2 steps in a row whose loss exceeds its running mean")
    mesh_samples: int = Field(8, ge=2, le=64, description="SDF samples per voxel edge for marching cubes")


class ExplicitFieldConfig(StrictModel):
    """The explicit hybrid system: sparse voxels with an SDF prior, one fine dense grid, a residual MLP.

    It only maps with given poses (poses.source gt or file); its per-frame protocol is the experiment's
    `mapping` and `loss` (engine.config.ExplicitExperiment). The SDF unit T is the experiment's
    truncation_m (the explicit system's reference implementation uses 0.05 m; docs/protocol.md,
    "truncation").
    """

    type: Literal["explicit"] = "explicit"
    voxel_m: float = Field(0.1, gt=0, le=10.0, description="edge of a sparse voxel (m)")
    fine_cell_m: float = Field(0.02, gt=0, le=10.0, description="cell of the fine dense feature grid (m), per axis")
    feature_dim: int = Field(2, ge=1, le=64, description="features of the fine grid")
    decoder_hidden: int = Field(32, ge=1, le=1024, description="hidden channels of the SDF-residual and colour MLPs")
    max_vertices: int = Field(200_000, ge=8, description="capacity of the per-vertex SDF prior table")
    min_points: int = Field(10, ge=1, description="a voxel is allocated when more depth points fall in it")
    inflate_margin: float = Field(
        0.1,
        ge=0,
        lt=0.5,
        description="add the face neighbour when the points' mean is this close to a face (fraction of a voxel)",
    )
    lr: ExplicitLearningRates = Field(default_factory=ExplicitLearningRates)


def morton_encode(coords: torch.Tensor) -> torch.Tensor:
    """Interleave the bits of integer coordinates [N,3] (each in +-2^20) into int64 Morton codes [N]."""
    shifted = coords.to(torch.int64) + COORD_OFFSET
    if len(shifted) and (shifted.min() < 0 or shifted.max() >= (1 << COORD_BITS)):
        raise ValueError(
            f"voxel coordinates outside +-{COORD_OFFSET} voxels; the scene is too far from the origin for "
            "this voxel size (raise field.voxel_m or recentre the scene)"
        )
    return _spread_bits(shifted[:, 0]) | (_spread_bits(shifted[:, 1]) << 1) | (_spread_bits(shifted[:, 2]) << 2)


def morton_decode(codes: torch.Tensor) -> torch.Tensor:
    """Integer coordinates [N,3] of Morton codes [N] (the inverse of morton_encode)."""
    axes = [_compact_bits(codes >> axis) for axis in range(3)]
    return torch.stack(axes, dim=1) - COORD_OFFSET


def _corner_keys(coords: torch.Tensor) -> torch.Tensor:
    """Morton codes [N*8] of the 8 vertices of voxels at integer coordinates [N,3], corner order per voxel."""
    return morton_encode((coords[:, None, :] + CORNERS.to(coords.device)).reshape(-1, 3))


def _compact_bits(x: torch.Tensor) -> torch.Tensor:
    """Gather bits 0, 3, 6, ... of x into a 21-bit integer (the inverse of _spread_bits)."""
    x = x & 0x1249249249249249
    x = (x ^ (x >> 2)) & 0x10C30C30C30C30C3
    x = (x ^ (x >> 4)) & 0x100F00F00F00F00F
    x = (x ^ (x >> 8)) & 0x1F0000FF0000FF
    x = (x ^ (x >> 16)) & 0x1F00000000FFFF
    x = (x ^ (x >> 32)) & 0x1FFFFF
    return x


def _spread_bits(x: torch.Tensor) -> torch.Tensor:
    """Put bit k of a 21-bit integer at bit 3k (the classic magic-number spread)."""
    x = x & 0x1FFFFF
    x = (x | (x << 32)) & 0x1F00000000FFFF
    x = (x | (x << 16)) & 0x1F0000FF0000FF
    x = (x | (x << 8)) & 0x100F00F00F00F00F
    x = (x | (x << 4)) & 0x10C30C30C30C30C3
    x = (x | (x << 2)) & 0x1249249249249249
    return x


class KeyIndex:
    """A growable hash map from int64 keys to consecutive ids 0, 1, 2, ... (sorted keys + searchsorted)."""

    def __init__(self, device: torch.device | str = "cpu") -> None:
        self.sorted_keys = torch.empty(0, dtype=torch.int64, device=device)
        self.sorted_ids = torch.empty(0, dtype=torch.int64, device=device)

    def __len__(self) -> int:
        return len(self.sorted_keys)

    def find(self, keys: torch.Tensor) -> torch.Tensor:
        """Ids of `keys` [N], -1 where a key is absent."""
        if len(self.sorted_keys) == 0:
            return torch.full_like(keys, -1)
        pos = torch.searchsorted(self.sorted_keys, keys).clamp(max=len(self.sorted_keys) - 1)
        found = self.sorted_keys[pos] == keys
        return torch.where(found, self.sorted_ids[pos], torch.full_like(keys, -1))

    def insert(self, keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Add the absent keys with new ids; returns (ids of `keys` [N], the new unique keys in id order)."""
        ids = self.find(keys)
        new_keys = torch.unique(keys[ids < 0])  # sorted; ids are handed out in that order
        if len(new_keys):
            new_ids = torch.arange(len(self), len(self) + len(new_keys), device=keys.device)
            keys_all = torch.cat([self.sorted_keys, new_keys])
            ids_all = torch.cat([self.sorted_ids, new_ids])
            order = torch.argsort(keys_all)
            self.sorted_keys, self.sorted_ids = keys_all[order], ids_all[order]
            ids = self.find(keys)
        return ids, new_keys


class SparseVoxels:
    """Allocated voxels and their vertices. Voxel v spans [coords[v], coords[v] + 1] * voxel_size.

    `corner_vertices[v, 4x + 2y + z]` is the vertex id of corner (x, y, z) in {0,1}^3 (z fastest), the
    reference implementation's corner order. Vertex ids index the SDF prior table.
    """

    def __init__(self, voxel_size: float, max_vertices: int, device: torch.device | str = "cpu") -> None:
        self.voxel_size = voxel_size
        self.max_vertices = max_vertices
        self.device = torch.device(device)
        self.voxel_index = KeyIndex(self.device)
        self.vertex_index = KeyIndex(self.device)
        self.coords = torch.empty(0, 3, dtype=torch.int64, device=self.device)  # [V, 3] in id order
        self.corner_vertices = torch.empty(0, 8, dtype=torch.int64, device=self.device)

    def __len__(self) -> int:
        return len(self.coords)

    @property
    def num_vertices(self) -> int:
        return len(self.vertex_index)

    def voxel_coords_of(self, points: torch.Tensor) -> torch.Tensor:
        """Integer voxel coordinates [N,3] of world points [N,3]."""
        return torch.floor(points / self.voxel_size).to(torch.int64)

    def lookup(self, coords: torch.Tensor) -> torch.Tensor:
        """Voxel ids [N] of integer voxel coordinates [N,3], -1 where not allocated."""
        return self.voxel_index.find(morton_encode(coords))

    def insert(self, coords: torch.Tensor) -> torch.Tensor:
        """Allocate voxels (and their 8 vertices) at integer coordinates [N,3]; returns their ids [N]."""
        keys = morton_encode(coords.to(self.device))
        corner_keys = _corner_keys(coords.to(self.device))
        needed = self.num_vertices + len(torch.unique(corner_keys[self.vertex_index.find(corner_keys) < 0]))
        if needed > self.max_vertices:
            raise ValueError(
                f"the explicit map needs {needed} vertices but field.max_vertices is {self.max_vertices}; "
                "raise field.max_vertices (4 bytes each) or field.voxel_m"
            )
        ids, new_keys = self.voxel_index.insert(keys)
        if len(new_keys):
            new_coords = morton_decode(new_keys)
            vertex_ids, _ = self.vertex_index.insert(_corner_keys(new_coords))
            self.coords = torch.cat([self.coords, new_coords])
            self.corner_vertices = torch.cat([self.corner_vertices, vertex_ids.reshape(-1, 8)])
        return ids

    def allocate_from_points(self, points: torch.Tensor, min_points: int, inflate_margin: float) -> torch.Tensor:
        """Allocate the voxels that hold more than `min_points` of the points [N,3].

        A kept voxel whose points' mean lies within `inflate_margin` (fraction of a voxel) of a face also
        allocates the face neighbour on that side, so that surfaces near a face stay inside the map.
        Returns the ids of every voxel this call touched (the frame's seen voxels), sorted.
        """
        codes = morton_encode(self.voxel_coords_of(points))
        unique, inverse, counts = torch.unique(codes, return_inverse=True, return_counts=True)
        sums = torch.zeros(len(unique), 3, dtype=points.dtype, device=points.device).index_add_(0, inverse, points)
        keep = counts > min_points
        kept, mean = morton_decode(unique[keep]), sums[keep] / counts[keep, None]
        frac = mean / self.voxel_size - kept  # position of the mean inside its voxel, [0, 1)^3
        grown = [kept]
        for axis in range(3):
            for side, near_face in ((-1, frac[:, axis] < inflate_margin), (1, frac[:, axis] > 1 - inflate_margin)):
                shifted = kept[near_face].clone()
                shifted[:, axis] += side
                grown.append(shifted)
        seen = torch.cat(grown)
        return torch.unique(self.insert(seen))

    def min_corners(self, voxel_ids: torch.Tensor) -> torch.Tensor:
        """World positions [N,3] of the min corners of voxels."""
        return self.coords[voxel_ids].to(torch.float32) * self.voxel_size


class ExplicitField(nn.Module):
    """SDF prior on sparse voxel vertices + fine dense grid + residual/colour MLPs (paper section 4.2: the
    decoded SDF residual plus the prior stored with the voxels).

    Every query names the voxel each point lies in (sampling and meshing know it), so a point on a face
    shared by two voxels is never looked up in an unallocated neighbour.
    """

    # buffers
    bound: torch.Tensor  # [3, 2] float32
    vertex_has_prior: torch.Tensor  # [max_vertices] bool
    voxel_has_prior: torch.Tensor  # [max_vertices] bool

    def __init__(self, config: ExplicitFieldConfig, bound: torch.Tensor, device: torch.device | str = "cpu") -> None:
        super().__init__()
        self.config = config
        self.register_buffer("bound", torch.as_tensor(bound, dtype=torch.float32).reshape(3, 2).clone())
        self.voxels = SparseVoxels(config.voxel_m, config.max_vertices, device)
        self.prior = nn.Parameter(torch.zeros(config.max_vertices))
        # first writer wins: a vertex keeps the prior of the first voxel accepted around it
        self.register_buffer("vertex_has_prior", torch.zeros(config.max_vertices, dtype=torch.bool))
        # a voxel has at most as many ids as there are vertices (its min corner is its own vertex)
        self.register_buffer("voxel_has_prior", torch.zeros(config.max_vertices, dtype=torch.bool))
        extent = self.bound[:, 1] - self.bound[:, 0]
        self.grid = DenseGrid(extent, [config.fine_cell_m], config.feature_dim)
        inputs = config.feature_dim + 3
        self.sdf_mlp = nn.Sequential(
            nn.Linear(inputs, config.decoder_hidden, bias=False),
            nn.ReLU(),
            nn.Linear(config.decoder_hidden, 1, bias=False),
        )
        self.rgb_mlp = nn.Sequential(
            nn.Linear(inputs, config.decoder_hidden, bias=False),
            nn.ReLU(),
            nn.Linear(config.decoder_hidden, 3, bias=False),
        )
        self.to(device)

    def param_groups(self) -> list[dict]:
        """Adam groups: the dense grid, both MLPs and the SDF prior, each at its configured rate."""
        lr = self.config.lr
        return [
            {"params": list(self.grid.parameters()), "lr": lr.grid, "name": "grid"},
            {
                "params": list(self.sdf_mlp.parameters()) + list(self.rgb_mlp.parameters()),
                "lr": lr.decoder,
                "name": "decoder",
            },
            {"params": [self.prior], "lr": lr.prior, "name": "prior"},
        ]

    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        """p_hat = (p - b_min) / (b_max - b_min) per axis."""
        return (points - self.bound[:, 0]) / (self.bound[:, 1] - self.bound[:, 0])

    def prior_at(self, points: torch.Tensor, voxel_ids: torch.Tensor) -> torch.Tensor:
        """Trilinear interpolation [N] of the 8 vertex priors of each point's voxel."""
        local = (points - self.voxels.min_corners(voxel_ids)) / self.voxels.voxel_size  # [N, 3] in [0, 1]
        corners = CORNERS.to(points.device)
        weights = torch.where(corners.bool(), local[:, None, :], 1.0 - local[:, None, :]).prod(-1)  # [N, 8]
        return (self.prior[self.voxels.corner_vertices[voxel_ids]] * weights).sum(-1)

    def forward(self, points: torch.Tensor, voxel_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(sdf [N] in truncation units, rgb [N, 3] in [0, 1]) at world points [N, 3] inside voxels [N]."""
        p_hat = self.normalise(points)
        features = self.grid(p_hat)
        residual = self.sdf_mlp(torch.cat([features, p_hat], -1)).squeeze(-1)
        rgb = torch.sigmoid(self.rgb_mlp(torch.cat([p_hat, features], -1)))
        return residual + self.prior_at(points, voxel_ids), rgb

    @torch.no_grad()
    def initialise_prior(
        self, depth: torch.Tensor, c2w: torch.Tensor, intrinsics: Intrinsics, truncation: float
    ) -> int:
        """Projective SDF prior for voxels not initialised yet; returns how many were accepted.

        Each corner of a voxel is projected into the depth map (OpenGL camera, looking along -z); its prior
        is (D[v, u] - z) / T at the rounded pixel. A voxel is accepted only when all 8 corners project
        inside the image onto a valid depth, in front of the camera, with |D - z| <= sqrt(6) * voxel_size;
        a rejected voxel is retried on later frames.
        """
        pending = torch.nonzero(~self.voxel_has_prior[: len(self.voxels)]).squeeze(1)
        if len(pending) == 0:
            return 0
        corners = self.voxels.min_corners(pending)[:, None, :] + CORNERS.to(depth.device) * self.voxels.voxel_size
        w2c = torch.linalg.inv(c2w.to(torch.float64)).to(torch.float32)
        cam = corners.reshape(-1, 3) @ w2c[:3, :3].T + w2c[:3, 3]
        z = -cam[:, 2]
        safe_z = torch.where(z > 0, z, torch.ones_like(z))
        u = torch.round(intrinsics.fx * cam[:, 0] / safe_z + intrinsics.cx).long()
        v = torch.round(-intrinsics.fy * cam[:, 1] / safe_z + intrinsics.cy).long()
        inside = (z > 0) & (u >= 0) & (u < intrinsics.width) & (v >= 0) & (v < intrinsics.height)
        measured = depth[v.clamp(0, intrinsics.height - 1), u.clamp(0, intrinsics.width - 1)]
        distance = measured - z
        ok = inside & (measured > 0) & (distance.abs() <= math.sqrt(6.0) * self.voxels.voxel_size)
        accepted = ok.reshape(-1, 8).all(dim=1)
        vertex_ids = self.voxels.corner_vertices[pending[accepted]].reshape(-1)
        values = (distance.reshape(-1, 8)[accepted] / truncation).reshape(-1)
        first = ~self.vertex_has_prior[vertex_ids]
        # a vertex shared by two voxels accepted in this call takes the first occurrence's value
        unique_ids, position = _first_occurrence(vertex_ids[first])
        self.prior[unique_ids] = values[first][position]
        self.vertex_has_prior[unique_ids] = True
        self.voxel_has_prior[pending[accepted]] = True
        return int(accepted.sum())


def _first_occurrence(ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unique values of ids and the index of each one's first occurrence."""
    unique, inverse = torch.unique(ids, return_inverse=True)
    position = torch.full((len(unique),), len(ids), dtype=torch.int64, device=ids.device)
    position.scatter_reduce_(0, inverse, torch.arange(len(ids), device=ids.device), reduce="amin")
    return unique, position
