"""Marching cubes inside the explicit system's allocated voxels (the paper's section 4.2)."""

from __future__ import annotations

import numpy as np
import torch

from engine.fields.explicit import ExplicitField
from engine.mesh import Mesh


@torch.no_grad()
def extract_voxel_mesh(field: ExplicitField, samples: int = 8, chunk: int = 262_144) -> Mesh:
    """Marching cubes inside every allocated voxel, the pieces joined into one mesh.

    Each voxel's SDF is sampled on a samples^3 lattice spanning the voxel, faces included; voxels
    without a sign change are skipped. The lattices of all voxels form one global lattice, and every
    global lattice point is evaluated once, so neighbouring voxels see bit-identical values on their
    shared face, marching cubes puts identical vertices there, and those are merged exactly (the
    reference implementation keeps them duplicated). Vertex colours come from the colour head at the
    vertex.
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
    points = torch.stack([unique // (span[1] * span[2]), unique // span[2] % span[1], unique % span[2]], -1) + lowest
    points = points.to(torch.float32) * (voxels.voxel_size / cells)
    values = torch.cat([field(points[i : i + chunk], owner[i : i + chunk])[0] for i in range(0, len(points), chunk)])
    sdf = values[inverse].reshape(len(voxels), samples, samples, samples)

    crossing = torch.nonzero((sdf.amin((1, 2, 3)) < 0) & (sdf.amax((1, 2, 3)) > 0)).squeeze(1)
    pieces, faces, owners, offset = [], [], [], 0
    for grid, coord, voxel in zip(
        sdf[crossing].cpu().numpy(), voxels.coords[crossing].cpu().numpy(), crossing.tolist()
    ):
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
    owner_ids = torch.as_tensor(np.concatenate(owners)[first], device=device)
    corners = torch.as_tensor(vertices, dtype=torch.float32, device=device)
    colours = torch.cat(
        [field(corners[i : i + chunk], owner_ids[i : i + chunk])[1] for i in range(0, len(corners), chunk)]
    )
    return Mesh(vertices, faces.astype(np.int64), colours.cpu().numpy().astype(np.float64))


def _empty_mesh() -> Mesh:
    return Mesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)))
