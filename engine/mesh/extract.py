"""Marching-cubes mesh extraction from a field (docs/protocol.md, "meshing").

The raw normalised SDF is sampled on linspace(min, max, N + 1) per axis with N = round(L / voxel), and
skimage's marching cubes runs at level 0 on the cubes whose 8 corners all have |s| < truncation_units
(the reference implementation skips the others, so a truncated or unobserved region gives no spurious
surface).
Vertices are in world metres, coloured by the field's colour at the vertices.
"""

from __future__ import annotations

import numpy as np
import torch
from skimage.measure import marching_cubes

from engine.fields.field import Field, as_bound
from engine.mesh import Mesh


def _query(fn, points: np.ndarray, chunk: int, device: torch.device) -> torch.Tensor:
    """fn over points [N, 3] in chunks, without gradients; the results concatenated on the CPU."""
    with torch.no_grad():
        return torch.cat(
            [fn(torch.from_numpy(points[i : i + chunk]).to(device)).cpu() for i in range(0, len(points), chunk)]
        )


def cube_mask(volume: np.ndarray, truncation_units: float) -> tuple[np.ndarray, bool]:
    """(mask for skimage, whether any kept cube straddles level 0).

    A cube (i, j, k) is kept when all 8 corners have |s| < truncation_units; skimage's Lewiner
    implementation reads a cube's mask at its far corner (i+1, j+1, k+1) (checked in tests/render).
    """
    inside = np.abs(volume) < truncation_units
    shape = tuple(n - 1 for n in volume.shape)
    keep = np.ones(shape, dtype=bool)
    lowest = np.full(shape, np.inf, dtype=volume.dtype)
    highest = np.full(shape, -np.inf, dtype=volume.dtype)
    for dx, dy, dz in np.ndindex(2, 2, 2):
        corner = (slice(dx, dx + shape[0]), slice(dy, dy + shape[1]), slice(dz, dz + shape[2]))
        keep &= inside[corner]
        lowest = np.minimum(lowest, volume[corner])
        highest = np.maximum(highest, volume[corner])
    mask = np.zeros(volume.shape, dtype=bool)
    mask[1:, 1:, 1:] = keep
    return mask, bool((keep & (lowest < 0) & (highest > 0)).any())


def extract_mesh(
    field: Field,
    bound: torch.Tensor | np.ndarray,
    voxel_m: float = 0.02,
    chunk: int = 65536,
    truncation_units: float = 3.0,
) -> Mesh:
    """Mesh of the zero level set of field.sdf inside bound [3, 2] (metres); 0 faces if there is none."""
    b = as_bound(bound).numpy()
    if voxel_m <= 0:
        raise ValueError(f"voxel_m must be positive, got {voxel_m}")
    extent = b[:, 1] - b[:, 0]
    cells = np.maximum(np.round(extent / voxel_m + 0.0005).astype(int), 1)
    axes = [np.linspace(b[i, 0], b[i, 1], cells[i] + 1, dtype=np.float32) for i in range(3)]
    bound_min = field.bound_min
    assert isinstance(bound_min, torch.Tensor)  # the buffer Field.__init__ registers
    device = bound_min.device
    # Slabs of x planes, so that the sample coordinates never exist all at once (a room at 2 cm has ~10^8).
    slab = max(1, chunk // (len(axes[1]) * len(axes[2])))
    slabs = []
    for start in range(0, len(axes[0]), slab):
        points = np.stack(np.meshgrid(axes[0][start : start + slab], axes[1], axes[2], indexing="ij"), -1)
        slabs.append(_query(field.sdf, points.reshape(-1, 3), chunk, device).numpy().reshape(points.shape[:3]))
    volume = np.concatenate(slabs, 0)
    mask, has_surface = cube_mask(volume, truncation_units)
    if not has_surface:
        return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)))
    spacing = tuple(float(s) for s in extent / cells)
    verts, faces, _, _ = marching_cubes(volume, 0.0, spacing=spacing, mask=mask)
    verts = (verts + b[:, 0]).astype(np.float32)
    colours = _query(lambda p: field(p)[1], verts, chunk, device).numpy()
    return Mesh(verts.astype(np.float64), faces.astype(np.int64), colours.astype(np.float64))
