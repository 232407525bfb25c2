"""Multi-level hash grid (paper Table 1, Phi_hash): the dense grid's interpolation with instant-ngp indexing.

A level whose vertices fit the table is indexed densely (as tiny-cuda-nn does); a larger level uses the
spatial hash (x * 1) xor (y * 2654435761) xor (z * 805459861) in uint32 arithmetic, modulo the table size
(a power of two).
tiny-cuda-nn is deliberately not used even where installed: its grid is isotropic in p_hat, which would
contradict the per-axis cells in metres (docs/protocol.md, "grid cells") and make results
machine-dependent.
"""

from __future__ import annotations

import torch

from engine.fields.dense import DenseGrid

HASH_PRIMES = (1, 2654435761, 805459861)


def spatial_hash(x: torch.Tensor, y: torch.Tensor, z: torch.Tensor, table_size: int) -> torch.Tensor:
    """instant-ngp hash of integer vertex coordinates (int64 >= 0, broadcastable) into [0, table_size), a
    power of two of at most 2^32 rows (the grid's 2 ** log2_table_size)."""
    if table_size & (table_size - 1) or not 0 < table_size <= 2**32:
        raise ValueError(f"spatial_hash: table_size must be a power of two up to 2^32, got {table_size}")
    # Each product stays below 2^63 for coordinates < 2^31, so int64 holds it exactly. The uint32
    # wrap-around and the modulo are both a mask of the low bits, and xor commutes with a mask, so one mask
    # of the low log2(table_size) bits after the xors gives the same rows.
    h = (x * HASH_PRIMES[0]) ^ (y * HASH_PRIMES[1]) ^ (z * HASH_PRIMES[2])
    return h & (table_size - 1)


class HashGrid(DenseGrid):
    """Levels with at most 2**log2_table_size rows; larger levels share their rows through the hash."""

    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int, log2_table_size: int = 19):
        self.max_rows = 2**log2_table_size
        super().__init__(extent, cells_m, feature_dim)

    def hashed(self, level: int) -> bool:
        return super().table_size(level) > self.max_rows

    def table_size(self, level: int) -> int:
        return min(super().table_size(level), self.max_rows)

    def index(self, level: int, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        if self.hashed(level):
            return spatial_hash(x, y, z, self.max_rows)
        return super().index(level, x, y, z)

    def corner_rows(self, level: int, i0: torch.Tensor) -> torch.Tensor:
        if not self.hashed(level):
            return super().corner_rows(level, i0)
        # the hash is not linear in the coordinates: every corner is hashed from its own coordinates
        ix, iy, iz = (torch.stack([origin, origin + 1]) for origin in i0)  # [2, N] each
        return self.index(level, ix[None, None], iy[None, :, None], iz[:, None, None]).reshape(8, -1)
