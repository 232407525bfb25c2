"""Factorisation encoding, the paper's "Fact." (Table 1, Phi_fac): per level (sum of planes) * (sum of lines).

The planes are a tri-plane (whole-plane sampling); each level adds three lines [1, C, R, 1] along x, y, z,
interpolated linearly at p_hat's coordinate on their axis, with R = cells + 1 vertices, vertex k at
p_hat = k / cells (the planes' pixels). This elementwise product of the plane sum and the line sum is what
the reference implementation computes (not TensoRF's sum of matched plane-line products).
"""

from __future__ import annotations

import torch
from torch import nn

from engine.fields.dense import channel_dot
from engine.fields.encoding import Encoding
from engine.fields.triplane import TriPlane, _normal_parameter, plane_coordinates


# copies of a line that its gradient is summed into (_LineSums.backward)
SPREAD = 4


class _LineSums(torch.autograd.Function):
    """Per level the sum of its three lines at p [N, 3] (p_hat clamped into [0, 1]): [C*L, N], channel-major
    with the levels stacked, as the planes' features_cn. The axes are read as strided columns of p (a
    transposed copy of p would cost more than the products that read them).

    One node for every line, rather than a `grid_sample` of each line as an image of width 1: that kernel
    computes four corners of which two lie outside such an image, and its coordinates needed a stacked
    [N, 3, 2] tensor. The backward computes the point gradient, and the lines' only when they are trained
    (mapping). p_hat = 1 falls in the last cell at weight 1, so on the box's faces the point gradient is that
    cell's slope, as in the dense grid (grid_sample gives 0 there).
    """

    @staticmethod
    def forward(ctx, p, cells, *lines):
        channels = lines[0].shape[1]
        sums, saved = [], []
        for level, level_cells in enumerate(cells):
            total = None
            for axis, n in enumerate(level_cells):
                vertices = lines[3 * level + axis].view(channels, n + 1)
                q = p[:, axis] * n
                lower = q.floor().long().clamp_max_(n - 1)
                frac = q.sub_(lower)
                low = vertices.index_select(1, lower)
                step = vertices.index_select(1, lower + 1).sub_(low)
                value = torch.addcmul(low, step, frac)
                total = value if total is None else total.add_(value)
                saved += [lower, frac, step]
            sums.append(total)
        ctx.cells = cells
        ctx.save_for_backward(*saved)
        return sums[0] if len(sums) == 1 else torch.cat(sums, 0)

    @staticmethod
    def backward(ctx, grad_out):
        saved = ctx.saved_tensors
        channels = grad_out.shape[0] // len(ctx.cells)
        grad_p = None
        if ctx.needs_input_grad[0]:
            grad_p = torch.zeros(3, grad_out.shape[1], dtype=grad_out.dtype, device=grad_out.device)  # [3, N]
        grad_lines = []
        if any(ctx.needs_input_grad[2:]):
            spread = torch.arange(grad_out.shape[1], device=grad_out.device) % SPREAD
        for level, level_cells in enumerate(ctx.cells):
            g = grad_out[level * channels : (level + 1) * channels]
            for axis, n in enumerate(level_cells):
                line = 3 * level + axis
                lower, frac, step = saved[3 * line : 3 * line + 3]
                if grad_p is not None:  # d value / d p = step * n, summed over the channels
                    grad_p[axis].add_(channel_dot(g, step), alpha=n)
                if not ctx.needs_input_grad[2 + line]:
                    grad_lines.append(None)
                    continue
                # A line has few vertices and consecutive samples of a ray fall on the same ones, so one sum per
                # vertex would be a chain of dependent adds: sample i adds into copy i % SPREAD of the line,
                # and the copies are summed after. One 1-D index_add_ per channel and corner.
                rows = lower + spread * (n + 1)
                above = rows + 1
                grad = torch.zeros(channels, SPREAD, n + 1, dtype=grad_out.dtype, device=grad_out.device)
                for c in range(channels):
                    copies = grad[c].view(-1)
                    upper = g[c] * frac
                    copies.index_add_(0, rows, g[c] - upper)
                    copies.index_add_(0, above, upper)
                grad_lines.append(grad.sum(1).view(1, channels, n + 1, 1))
        return (None if grad_p is None else grad_p.t()), None, *grad_lines


class Factorisation(Encoding):
    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int):
        super().__init__()
        self.out_dim = feature_dim * len(cells_m)
        self.planes = TriPlane(extent, cells_m, feature_dim)
        self.lines = nn.ParameterList(
            _normal_parameter(1, feature_dim, cells[axis] + 1, 1) for cells in self.planes.cells for axis in range(3)
        )

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"plane": list(self.planes.planes) + list(self.lines)}

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        planes = self.planes.features_cn(plane_coordinates(p_hat))
        # p_hat is clamped a second time, not shared with plane_coordinates' clamp: one shared clamp would
        # change the order in which autograd sums p_hat's gradient, and so the boards' trajectories
        lines = _LineSums.apply(p_hat.clamp(0.0, 1.0), tuple(self.planes.cells), *self.lines)
        return (planes * lines).t()
