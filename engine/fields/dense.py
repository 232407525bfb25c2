"""Multi-level dense feature grid with trilinear interpolation (paper Table 1, Phi_dense), pure torch.

Level l has n_l = (nx, ny, nz) cells of at most the configured size in metres per axis, and a vertex at
every cell corner: vertex (i, j, k) sits at p_hat = (i/nx, j/ny, k/nz), so the interpolant is exact at
the vertices and trilinear inside a cell. Features are laid out level-major: [level0 f0..fC-1, level1 ...].

The interpolation of one level is one autograd node (`_Trilinear`): the forward gathers the 8 corners
once; the backward computes only what is asked for, the position gradient analytically from the saved
corners (tracking: the table is frozen) and the table gradient from the corner weights (mapping), either
dense or, with `sparse_grad`, as a coalesced sparse tensor over the rows the batch touched (for the lazy
Adam of engine/fields/sparse_adam.py, so a step costs what the batch touches, not the table size).
"""

from __future__ import annotations

import torch
from torch import nn

from engine.fields.encoding import Encoding, axis_cells
from engine.fields.rows import gather_rows


def _axis_weights(frac: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per axis the weights [2, N] of the lower and upper corner, from frac [3, N]."""
    fx, fy, fz = frac
    return torch.stack([1.0 - fx, fx]), torch.stack([1.0 - fy, fy]), torch.stack([1.0 - fz, fz])


def channel_dot(a: torch.Tensor | tuple[torch.Tensor, ...], b: torch.Tensor) -> torch.Tensor:
    """sum_c a[c] * b[c] over the channels c of two sequences of per-channel tensors (a [C, ...] tensor, or
    a tuple such as an unbind), one multiply-add per channel along the samples.

    For a few channels (the paper's 2) that is several times faster than a reduction over an innermost axis
    of length C, which the CPU cannot vectorise (docs/benchmarks.md). The channels of b are often rows of a
    transposed view (the decoder's input gradient, decoders.Linear): a product with the whole tensor would
    inherit that layout, each channel's row on its own is contiguous along the samples.
    """
    total = a[0] * b[0]
    for c in range(1, len(a)):
        total.addcmul_(a[c], b[c])
    return total


def _corner_dot(corners: torch.Tensor, grad_out: torch.Tensor) -> torch.Tensor:
    """sum_c corners[k, n, c] * grad_out[n, c]: [8, N] from corners [8, N, C] and grad_out [N, C]."""
    if grad_out.shape[1] > 4:  # grad_out may be a transposed slice: contiguous, or the [8, N, C] product inherits it
        return (corners * grad_out.contiguous()[None]).sum(-1)
    return channel_dot(corners.unbind(-1), grad_out.t())


def _row_sums(index: torch.Tensor, w: torch.Tensor, grad_out: torch.Tensor, rows: int) -> torch.Tensor:
    """[rows, C]: the sum of w[k, n] * grad_out[n, c] over the corners k and samples n into row index[k * N + n].

    One 1-D index_add_ per channel: on a [8 N, C] source index_add_ takes a scatter path about twice as slow
    for C = 2 (docs/benchmarks.md).
    """
    channels = grad_out.shape[1]
    sums = torch.zeros(channels, rows, dtype=grad_out.dtype, device=grad_out.device)
    flat_w = w.view(-1, grad_out.shape[0])
    for c in range(channels):
        sums[c].index_add_(0, index, (flat_w * grad_out[:, c]).view(-1))
    return sums.t().contiguous()


class RowScratch:
    """Per-table buffers that turn gathered rows into their sorted unique set without sorting:
    a touched mask and each row's position in the unique list (only read where the mask was set)."""

    def __init__(self) -> None:
        # empty until the first call, whose table (at least one row) never matches their size
        self.mask = torch.zeros(0, dtype=torch.bool)
        self.position = torch.empty(0, dtype=torch.int64)

    def unique(self, rows: torch.Tensor, table_rows: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(sorted unique rows [K], inverse [len(rows)]) of int64 rows in [0, table_rows)."""
        if self.mask.numel() != table_rows or self.mask.device != rows.device:
            self.mask = torch.zeros(table_rows, dtype=torch.bool, device=rows.device)
            self.position = torch.empty(table_rows, dtype=torch.int64, device=rows.device)
        self.mask.index_fill_(0, rows, True)
        unique = self.mask.nonzero().squeeze(1)
        self.mask.index_fill_(0, unique, False)  # clean for the next call
        self.position.index_copy_(0, unique, torch.arange(len(unique), device=rows.device))
        return unique, self.position.index_select(0, rows)


class _Trilinear(torch.autograd.Function):
    """features [N, C] = sum over the 8 corners of w_corner * table[rows[corner]], w the product of the
    per-axis weights of frac [3, N]; rows [8, N] are corner-major, corner index 4 kz + 2 ky + kx.

    Corner-major [8, N] (rather than [N, 8]) keeps the long axis innermost in every elementwise product
    and reduction, which the CPU vectorises; with only C = 2 channels per row an [N, 8, C] layout leaves
    loops of length 2 (docs/benchmarks.md).
    """

    @staticmethod
    def forward(ctx, frac, table, rows, scratch):
        n, channels = frac.shape[1], table.shape[1]
        wx, wy, wz = _axis_weights(frac)
        w = (wz[:, None, None] * wy[None, :, None] * wx[None, None, :]).view(8, n, 1)
        corners = gather_rows(table, rows.view(-1)).view(8, n, channels)
        out = (corners * w).sum(0)
        ctx.table_shape = table.shape
        ctx.scratch = scratch  # None: a dense table gradient
        # the position gradient reuses the per-axis weights and the corners instead of recomputing them
        position = (wx, wy, wz, corners) if ctx.needs_input_grad[0] else ()
        ctx.save_for_backward(rows, w, *position)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        rows, w, *position = ctx.saved_tensors
        grad_frac = grad_table = None
        if ctx.needs_input_grad[1]:
            flat_rows = rows.view(-1)
            if ctx.scratch is None:
                grad_table = _row_sums(flat_rows, w, grad_out, ctx.table_shape[0])
            else:
                unique, inverse = ctx.scratch.unique(flat_rows, ctx.table_shape[0])
                grad_table = torch.sparse_coo_tensor(
                    unique[None],
                    _row_sums(inverse, w, grad_out, len(unique)),
                    ctx.table_shape,
                    is_coalesced=True,
                    check_invariants=False,
                )
        if ctx.needs_input_grad[0]:
            # d out / d frac_a: the corner differences along axis a, weighted by the other two axes
            wx, wy, wz, corners = position
            g = _corner_dot(corners, grad_out).view(2, 2, 2, -1)  # [z, y, x, N]
            gx = ((g[:, :, 1] - g[:, :, 0]) * (wz[:, None] * wy[None, :])).sum((0, 1))
            gy = ((g[:, 1] - g[:, 0]) * (wz[:, None] * wx[None, :])).sum((0, 1))
            gz = ((g[1] - g[0]) * (wy[:, None] * wx[None, :])).sum((0, 1))
            grad_frac = torch.stack([gx, gy, gz])
        return grad_frac, grad_table, None, None


class DenseGrid(Encoding):
    """Trilinearly interpolated feature tables, one per level, indexed x + y*rx + z*rx*ry.

    `sparse_grad` (set by the mapper for the lazy Adam): the tables' gradients are sparse tensors over
    the touched rows instead of dense tensors of the tables' size.
    """

    cells_tensor: torch.Tensor  # buffer [levels, 3] int64
    corner_offsets: torch.Tensor  # buffer [levels, 8] int64

    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int):
        super().__init__()
        self.feature_dim = feature_dim
        self.out_dim = feature_dim * len(cells_m)
        self.cells = [axis_cells(extent, c) for c in cells_m]
        self.sparse_grad = False
        self._scratch = [RowScratch() for _ in cells_m]
        # the same cell counts as a device tensor, so the forward pass needs no host-to-device copy
        self.register_buffer("cells_tensor", torch.tensor(self.cells, dtype=torch.int64), persistent=False)
        self.register_buffer("corner_offsets", self._corner_offsets(), persistent=False)
        self.tables = nn.ParameterList(
            nn.Parameter(torch.empty(self.table_size(level), feature_dim).uniform_(-1e-4, 1e-4))
            for level in range(len(cells_m))
        )

    def _corner_offsets(self) -> torch.Tensor:
        """[levels, 8] row offsets of a cell's corners from its origin, corner index 4 kz + 2 ky + kx."""
        offsets = []
        for level in range(len(self.cells)):
            rx, ry, _ = self.vertices(level)
            offsets.append([kx + ky * rx + kz * rx * ry for kz in (0, 1) for ky in (0, 1) for kx in (0, 1)])
        return torch.tensor(offsets, dtype=torch.int64)

    def vertices(self, level: int) -> tuple[int, int, int]:
        """Vertices per axis of a level (cells + 1)."""
        nx, ny, nz = self.cells[level]
        return nx + 1, ny + 1, nz + 1

    def table_size(self, level: int) -> int:
        rx, ry, rz = self.vertices(level)
        return rx * ry * rz

    def index(self, level: int, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Table rows of integer vertex coordinates (int64 tensors that broadcast together)."""
        rx, ry, _ = self.vertices(level)
        return x + y * rx + z * (rx * ry)

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"grid": list(self.tables)}

    def corner_rows(self, level: int, i0: torch.Tensor) -> torch.Tensor:
        """Table rows [8, N] of the corners of the cells with origin i0 [3, N], corner-major [z, y, x].

        The row index is linear in the vertex coordinates, so each corner's row is the origin's plus a
        fixed offset: one [N] index and one broadcast add instead of index arithmetic over [8, N].
        """
        return self.index(level, *i0)[None] + self.corner_offsets[level][:, None]

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        # Axis-major [3, N]: the per-axis arithmetic below then runs along the samples, which the CPU
        # vectorises; on [N, 3] each op broadcasts over rows of 3 (docs/benchmarks.md).
        p_axes = p_hat.t().contiguous().clamp(0.0, 1.0)
        features = []
        for level, table in enumerate(self.tables):
            cells = self.cells_tensor[level][:, None]
            q = p_axes * cells
            # Clamping the cell origin puts p_hat = 1 in the last cell (at weight 1), not past the grid.
            i0 = torch.minimum(q.floor().long(), cells - 1)
            frac = q - i0
            scratch = self._scratch[level] if self.sparse_grad else None
            features.append(_Trilinear.apply(frac, table, self.corner_rows(level, i0), scratch))
        return torch.cat(features, -1)
