"""Ray-voxel intersection against dense sampling along the rays, sampling inside voxels, the loss."""

import math

import pytest
import torch

from engine.fields.explicit import ExplicitLossWeights, SparseVoxels
from engine.render.voxels import VoxelOctree, sample_in_hits
from engine.slam.losses import explicit_loss

VOXEL = 0.1
STEP = 5e-4  # brute-force sampling step along the rays (m)


def random_scene(seed: int, rays: int) -> tuple[SparseVoxels, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    voxels = SparseVoxels(VOXEL, max_vertices=100_000)
    voxels.insert(torch.randint(-12, 12, (1500, 3), generator=g))
    origins = (torch.rand(rays, 3, generator=g) - 0.5) * 2.0
    dirs = torch.randn(rays, 3, generator=g)
    dirs[:5] = torch.tensor([[1.0, 0, 0], [0, -1, 0], [0, 0, 1], [1, 1, 0], [0, 1, -1]])  # axis-parallel cases
    return voxels, origins, dirs


def dense_reference(voxels: SparseVoxels, origins, dirs, max_t: float) -> list[dict[int, tuple[float, float]]]:
    """Per ray: voxel id -> (first, last) t of the dense samples that fall in it."""
    t = torch.arange(0.0, max_t, STEP, dtype=torch.float64)
    out = []
    for o, d in zip(origins.double(), dirs.double()):
        ids = voxels.lookup(torch.floor((o + t[:, None] * d) / VOXEL).long())
        spans: dict[int, tuple[float, float]] = {}
        for voxel in ids.unique().tolist():
            if voxel >= 0:
                ts = t[ids == voxel]
                spans[voxel] = (float(ts.min()), float(ts.max()))
        out.append(spans)
    return out


def test_octree_hits_match_dense_sampling_along_the_rays():
    voxels, origins, dirs = random_scene(0, rays=60)
    max_t = 2.5
    hits = VoxelOctree(voxels).intersect(origins, dirs, max_hits=500, max_t=max_t)
    reference = dense_reference(voxels, origins, dirs, max_t)
    tolerance = STEP + 1e-5  # the dense samples are STEP apart in t; the octree works in float32
    checked = 0
    for ray, spans in enumerate(reference):
        valid = hits.valid[ray]
        found = dict(
            zip(hits.voxel[ray][valid].tolist(), zip(hits.t_in[ray][valid].tolist(), hits.t_out[ray][valid].tolist()))
        )
        # a corner clip shorter than the sampling step can hide between two samples: skip those
        long_enough = {v for v, (a, b) in found.items() if (b - a) > 2 * STEP and a + 2 * STEP < max_t}
        assert long_enough <= set(spans)
        assert set(spans) <= set(found)
        for voxel, (first, last) in spans.items():
            t_in, t_out = found[voxel]
            assert t_in <= first + 1e-5 and first - t_in <= tolerance
            assert last <= t_out + 1e-5 and (min(t_out, max_t) - last) <= tolerance
            checked += 1
        entries = hits.t_in[ray][valid]
        assert torch.all(entries[1:] >= entries[:-1])  # nearest first
    assert checked > 100


def test_max_hits_keeps_the_nearest_voxels():
    voxels, origins, dirs = random_scene(1, rays=40)
    all_hits = VoxelOctree(voxels).intersect(origins, dirs, max_hits=500, max_t=10.0)
    few = VoxelOctree(voxels).intersect(origins, dirs, max_hits=3, max_t=10.0)
    assert torch.equal(few.voxel, all_hits.voxel[:, :3])
    assert torch.equal(few.t_in, all_hits.t_in[:, :3])
    near = VoxelOctree(voxels).intersect(origins, dirs, max_hits=500, max_t=0.5)
    assert torch.all(near.t_in[near.valid] <= 0.5)


def test_samples_lie_inside_their_voxels_about_one_per_step():
    voxels, origins, dirs = random_scene(2, rays=50)
    hits = VoxelOctree(voxels).intersect(origins, dirs, max_hits=20, max_t=3.0)
    samples = sample_in_hits(hits, step=0.01, generator=torch.Generator().manual_seed(0))
    points = origins[:, None, :] + samples.z[..., None] * dirs[:, None, :]
    owner = voxels.lookup(torch.floor(points[samples.valid] / VOXEL).long())
    inside = owner == samples.voxel[samples.valid]
    assert inside.float().mean() > 0.999  # float rounding on a face may put a sample in the neighbour
    length = torch.where(hits.valid, hits.t_out - hits.t_in, torch.zeros_like(hits.t_in)).sum(1)
    assert torch.equal(samples.valid.sum(1), torch.ceil(length / 0.01).long())
    z = torch.where(samples.valid, samples.z, torch.full_like(samples.z, math.inf))
    assert torch.all(z[:, 1:] >= z[:, :-1])  # sorted along each ray
    centred = sample_in_hits(hits, step=0.01)  # without a generator: stratum centres, deterministic
    assert torch.equal(centred.z, sample_in_hits(hits, step=0.01).z)


def test_explicit_loss_on_hand_computed_samples():
    # one ray, sensor depth 1 m, T = 5 cm: two free-space samples and two within T of the surface
    z = torch.tensor([[0.5, 0.9, 1.0, 1.04, 10.0]], dtype=torch.float64)
    sdf = torch.tensor([[1.0, 0.5, 0.0, -0.2, 1.0]], dtype=torch.float64)
    valid = torch.tensor([[True, True, True, True, False]])  # the last slot is padding
    weights = ExplicitLossWeights(rgb=5, depth=1, sdf=50_000, fs=10)
    loss = explicit_loss(
        torch.tensor([[0.5, 0.5, 0.5]], dtype=torch.float64), torch.tensor([1.02], dtype=torch.float64), sdf, z, valid,
        torch.tensor([[0.6, 0.5, 0.2]], dtype=torch.float64), torch.tensor([1.0], dtype=torch.float64), 0.05, weights,
    )  # fmt: skip
    assert loss.rgb_l1.item() == pytest.approx((0.1 + 0.0 + 0.3) / 3)
    assert loss.depth_l1.item() == pytest.approx(0.02)
    assert loss.fs.item() == pytest.approx((0.0 + 0.25) / 4)  # means over the 4 real samples
    assert loss.sdf.item() == pytest.approx((0.0 + (1.04 - 0.2 * 0.05 - 1.0) ** 2) / 4)
    # 2 free and 2 near samples: each SDF term is balanced by (1 - 2/4)
    expected = 5 * loss.rgb_l1 + loss.depth_l1 + 10 * 0.5 * loss.fs + 50_000 * 0.5 * loss.sdf
    assert loss.total.item() == pytest.approx(expected.item())
    assert loss.rgb_mse.item() == pytest.approx((0.01 + 0.09) / 3)
