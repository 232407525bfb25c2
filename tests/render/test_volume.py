"""render_rays end to end on an analytic plane field, for every G."""

import pytest
import torch

from engine.fields.field import Field
from engine.render import SamplingConfig, build_renderer, render_rays
from engine.render.config import SdfDensityConfig, SdfDirectConfig, SdfSurfaceConfig

T = 0.1
BOUND = torch.tensor([[-3.0, 3.0], [-3.0, 3.0], [-4.0, 1.0]])
COLOUR = torch.tensor([0.2, 0.5, 0.7])
# Dense enough that the analytic depth error of direct / surface is far below 1 mm.
FINE = SamplingConfig(free_samples=200, surface_samples=150, jitter=False)


class PlaneField(Field):
    """The plane z_world = -2 m: s = (p_z + 2) / T, a constant colour."""

    def __init__(self):
        super().__init__(BOUND)
        self.offset = torch.nn.Parameter(torch.tensor(2.0))

    def sdf(self, points):
        return (points[:, 2] + self.offset) / T

    def forward(self, points):
        return self.sdf(points), COLOUR.expand(len(points), 3)

    def parameter_kinds(self):
        return {"decoder": [self.offset]}


def camera_rays(n: int = 5):
    u = torch.linspace(-0.5, 0.5, n)
    dirs = torch.stack([u, -0.3 * u, -torch.ones(n)], -1)  # |z| = 1: the parameter is z-depth
    return torch.zeros(n, 3, requires_grad=True), dirs


@pytest.mark.parametrize("cfg", [SdfDirectConfig(), SdfSurfaceConfig()], ids=["direct", "surface"])
def test_render_plane_depth_colour_and_pose_gradient(cfg):
    field, renderer = PlaneField(), build_renderer(cfg)
    origins, dirs = camera_rays()
    depth = torch.full((5,), 2.0)
    out = render_rays(field, renderer, origins, dirs, depth, sampling=FINE, truncation=T, bound=BOUND, progress=1.0)
    assert out.z.shape == out.sdf.shape == out.weights.shape == (5, 350)
    assert (out.depth - 2.0).abs().max() < 0.001
    torch.testing.assert_close(out.rgb, COLOUR.expand(5, 3), atol=2e-3, rtol=0)
    # Tracking needs gradients to the camera: moving the origin down by x shortens the depth by x.
    out.depth.sum().backward()
    assert origins.grad[:, 2].sub(1.0).abs().max() < 0.05 and origins.grad[:, :2].abs().max() < 0.05
    assert field.offset.grad is not None


def test_rays_without_depth_are_rendered_up_to_the_box():
    field, renderer = PlaneField(), build_renderer(SdfDirectConfig())
    origins, dirs = camera_rays()
    sampling = SamplingConfig(free_samples=900, surface_samples=100, jitter=False)
    out = render_rays(field, renderer, origins, dirs, torch.zeros(5), sampling=sampling, truncation=T, bound=BOUND)
    assert (out.z[:, -1] - 4.01).abs().max() < 1e-5  # uniform to the exit at z = -4 plus 1 cm
    assert (out.depth - 2.0).abs().max() < 0.002


def test_surface_renderer_under_no_grad_and_the_paper_sampling():
    field = PlaneField()
    origins, dirs = camera_rays()
    torch.manual_seed(0)
    with torch.no_grad():
        out = render_rays(
            field,
            build_renderer(SdfSurfaceConfig()),
            origins,
            dirs,
            torch.full((5,), 2.0),
            sampling=SamplingConfig(),
            truncation=T,
            bound=BOUND,
        )
    assert not out.depth.requires_grad and not out.sdf.requires_grad
    # 48 + 12 jittered samples: the plane still composites within a few millimetres
    assert (out.depth - 2.0).abs().max() < 0.005


def test_density_renderer_depth_in_front_of_the_plane_with_the_paper_sampling():
    field = PlaneField()
    origins, dirs = camera_rays()
    out = render_rays(
        field,
        build_renderer(SdfDensityConfig()),
        origins,
        dirs,
        torch.full((5,), 2.0),
        sampling=SamplingConfig(jitter=False),
        truncation=T,
        bound=BOUND,
    )
    torch.testing.assert_close(out.weights.sum(1), torch.ones(5), atol=1e-4, rtol=0)
    # the ESLAM-style G pulls depth towards the camera (see test_weights): ~19 mm at 48 + 12 samples
    assert ((2.0 - out.depth) > 0.01).all() and ((2.0 - out.depth) < 0.03).all()
