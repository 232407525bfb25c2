"""Sample depths: surface band, free-space extent, rays without depth, stratified jitter."""

import pytest
import torch
from pydantic import ValidationError

from engine.render import SamplingConfig, sample_depths
from engine.render.sampling import box_exit

T = 0.1
BOUND = torch.tensor([[-1.0, 2.0], [-1.0, 1.0], [-3.0, 0.5]])


def rays(n: int = 1):
    return torch.zeros(n, 3), torch.tensor([[0.0, 0.0, -1.0]]).expand(n, 3)


def test_band_and_free_samples_without_jitter():
    o, d = rays(2)
    z = sample_depths(torch.tensor([2.0, 0.5]), o, d, BOUND, SamplingConfig(jitter=False), T)
    assert z.shape == (2, 60)
    for row, depth in zip(z, [2.0, 0.5]):
        band = depth - 0.15 + 0.3 * torch.arange(12) / 11  # d +- 1.5 T, 12 samples, 2.73 cm apart
        free = 1.2 * depth * torch.arange(48) / 47  # 0 .. 1.2 d
        torch.testing.assert_close(row, torch.cat([band, free]).sort().values)
    assert (z[:, 1:] >= z[:, :-1]).all()


def test_rays_without_depth_sample_uniformly_to_the_box_exit():
    o = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [1.0, 0.5, -1.0], [0.2, -0.1, -1.0]])
    depth = torch.tensor([0.0, float("nan"), 1.0])  # NaN counts as no measurement
    # exits by hand: ray 0 leaves z = -3 at t = 3; ray 1 leaves x = 2 at t = 1.5 (y = 0.75, z = -1.5)
    torch.testing.assert_close(box_exit(o[:2], d[:2], BOUND), torch.tensor([3.0, 1.5]))
    z = sample_depths(depth, o, d, BOUND, SamplingConfig(jitter=False), T)
    torch.testing.assert_close(z[0], 3.01 * torch.arange(60) / 59)
    torch.testing.assert_close(z[1], 1.51 * torch.arange(60) / 59)
    assert z[2].max() == pytest.approx(1.2)  # the ray with depth uses band + free samples


def test_box_exit_of_axis_parallel_rays_and_rays_outside():
    o = torch.tensor([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    d = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    torch.testing.assert_close(box_exit(o, d, BOUND), torch.tensor([2.0, 0.0]))


def test_jitter_stays_between_midpoints_and_keeps_order():
    torch.manual_seed(0)
    o, d = rays(200)
    depth = torch.rand(200) * 3 + 0.2
    depth[:50] = 0
    cfg = SamplingConfig()
    plain = sample_depths(depth, o, d, BOUND, SamplingConfig(jitter=False), T)
    jittered = sample_depths(depth, o, d, BOUND, cfg, T)
    mids = 0.5 * (plain[:, 1:] + plain[:, :-1])
    lower = torch.cat([plain[:, :1], mids], -1)
    upper = torch.cat([mids, plain[:, -1:]], -1)
    assert ((jittered >= lower - 1e-6) & (jittered <= upper + 1e-6)).all()
    assert (jittered[:, 1:] >= jittered[:, :-1]).all()
    assert not torch.allclose(jittered, plain)
    # the draws spread over the whole stratum, not a fixed offset
    position = ((jittered - lower) / (upper - lower).clamp_min(1e-9))[upper - lower > 1e-6]
    assert position.min() < 0.05 and position.max() > 0.95 and abs(position.mean().item() - 0.5) < 0.02


def test_given_jitter_draws_place_the_samples_exactly():
    """Tracking passes one draw per frame: the same draws give the same samples, 0 and 1 the stratum ends."""
    o, d = rays(4)
    depth = torch.tensor([1.0, 2.0, 0.0, 0.7])
    cfg = SamplingConfig()
    plain = sample_depths(depth, o, d, BOUND, SamplingConfig(jitter=False), T)
    mids = 0.5 * (plain[:, 1:] + plain[:, :-1])
    lower = torch.cat([plain[:, :1], mids], -1)
    upper = torch.cat([mids, plain[:, -1:]], -1)
    torch.testing.assert_close(sample_depths(depth, o, d, BOUND, cfg, T, torch.zeros_like(plain)), lower)
    torch.testing.assert_close(
        sample_depths(depth, o, d, BOUND, cfg, T, torch.full_like(plain, 0.25)), lower + 0.25 * (upper - lower)
    )
    draws = torch.rand(plain.shape, generator=torch.Generator().manual_seed(5))
    assert torch.equal(
        sample_depths(depth, o, d, BOUND, cfg, T, draws), sample_depths(depth, o, d, BOUND, cfg, T, draws)
    )


def test_sample_counts_and_validation():
    o, d = rays(3)
    cfg = SamplingConfig(free_samples=10, surface_samples=4, surface_band=1.0, free_range=1.5, jitter=False)
    z = sample_depths(torch.tensor([1.0, 1.0, 0.0]), o, d, BOUND, cfg, truncation=0.05)
    assert z.shape == (3, 14)
    expected = torch.cat([1.0 - 0.05 + 0.1 * torch.arange(4) / 3, 1.5 * torch.arange(10) / 9]).sort().values
    torch.testing.assert_close(z[0], expected)
    with pytest.raises(ValidationError, match="at least 2"):
        SamplingConfig(free_samples=1, surface_samples=0)
    with pytest.raises(ValidationError, match="Extra inputs"):
        SamplingConfig(near=0.1)


def test_importance_draws_land_where_the_weights_are():
    """The strategy study's sampling variant: inverse-transform draws from the first pass's weights."""
    from engine.render.sampling import importance_depths

    z = torch.tensor([[0.0, 1.0, 2.0, 3.0, 4.0]])
    # all weight on samples 2 and 3: only the interval [2, 3] carries mass ((w2 + w3) / 2 = 0.5, its
    # neighbours (0 + 0.5) / 2 each: a quarter each of the mass in [1, 2] and [3, 4], a half in [2, 3])
    w = torch.tensor([[0.0, 0.0, 0.5, 0.5, 0.0]])
    u = torch.tensor([[0.1, 0.25, 0.5, 0.6, 0.9]])
    drawn = importance_depths(z, w, 5, u)
    # cdf at z = 1, 2, 3, 4: 0, 0.25, 0.75, 1.0; u = 0.1 -> 1 + 0.1 / 0.25 = 1.4; 0.5 -> 2 + 0.25 / 0.5 = 2.5
    torch.testing.assert_close(drawn, torch.tensor([[1.4, 2.0, 2.5, 2.7, 3.6]]))
    many = importance_depths(z, w, 4000, torch.rand(1, 4000, generator=torch.Generator().manual_seed(0)))
    assert ((many > 2) & (many < 3)).float().mean().item() == pytest.approx(0.5, abs=0.03)
    assert (many < 1).sum() == 0  # no mass before z = 1


def test_importance_without_weight_draws_uniformly_over_the_ray():
    from engine.render.sampling import importance_depths

    z = torch.tensor([[0.0, 0.5, 2.0]])  # unequal intervals: uniform per metre, not per interval
    drawn = importance_depths(z, torch.zeros(1, 3), 2, torch.tensor([[0.2, 0.5]]))
    torch.testing.assert_close(drawn, torch.tensor([[0.4, 1.0]]))


def test_render_rays_adds_the_importance_samples_near_the_surface():
    from engine.render import build_renderer
    from engine.render.config import SdfDirectConfig
    from engine.render.volume import render_rays

    class Plane(torch.nn.Module):
        """SDF of the plane z = -2 seen along -z, in units of T, grey everywhere."""

        def forward(self, points):
            sdf = ((points[:, 2] + 2.0) / T).clamp(-1.0, 1.0)
            return sdf, torch.full((len(points), 3), 0.5)

    o, d = rays(3)
    depth = torch.zeros(3)  # no depth: 60 uniform samples to the box exit (3 m), 5 cm apart
    plain = SamplingConfig(jitter=False)
    variant = SamplingConfig(jitter=False, importance_samples=30)
    args = dict(truncation=T, bound=BOUND)
    renderer = build_renderer(SdfDirectConfig())
    base = render_rays(Plane(), renderer, o, d, depth, sampling=plain, **args)
    more = render_rays(Plane(), renderer, o, d, depth, sampling=variant, **args)
    assert base.z.shape == (3, 60) and more.z.shape == (3, 90)
    assert (more.z[:, 1:] >= more.z[:, :-1]).all()
    # the 30 draws fall where SDF(direct) puts its weight: within T of the plane at 2 m
    near = lambda z: ((z - 2.0).abs() < T).sum(-1)  # noqa: E731
    assert (near(more.z) - near(base.z) == 30).all()
