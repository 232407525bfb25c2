"""A procedural colour texture: a function of the 3D surface point, so every view of it is consistent.

albedo(p, m) = clip(base[m] + contrast[m] * tanh(GAIN * F(p + offset[m])), 0, 1), where each colour channel
of F is its own random mix of N_WAVES plane waves with random directions, incommensurate random
wavelengths (10 cm to 1.5 m) and random phases (the channels share the waves: fewer sines to evaluate).
A sum of waves with incommensurate frequencies is not periodic, so the pattern never repeats over the room;
the per-material offset makes touching parts look different; tanh sharpens the pattern into blotches with
strong gradients, the signal photometric tracking needs. Wavelengths stay above about four
pixel footprints at 320x240 and room distances, so the images do not alias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_WAVES = 16
WAVELENGTH_RANGE = (0.1, 1.5)  # m
GAIN = 1.5


@dataclass(frozen=True)
class ProceduralTexture:
    base: np.ndarray  # [M, 3] float32 per-material base colour
    contrast: np.ndarray  # [M] float32 per-material pattern amplitude
    offset: np.ndarray  # [M, 3] per-material shift of the pattern (m)
    wave_vectors: np.ndarray  # [3, N_WAVES] float32, rad/m
    phases: np.ndarray  # [N_WAVES] float32
    mixing: np.ndarray  # [N_WAVES, 3] float32: each channel's weights of the waves, unit variance

    @classmethod
    def random(cls, rng: np.random.Generator, n_materials: int) -> ProceduralTexture:
        """A texture for `n_materials` materials, drawn from `rng`."""
        directions = rng.normal(size=(3, N_WAVES))
        directions /= np.linalg.norm(directions, axis=0)
        low, high = np.log(WAVELENGTH_RANGE)
        wavelengths = np.exp(rng.uniform(low, high, size=N_WAVES))  # log-uniform
        mixing = rng.normal(size=(N_WAVES, 3))
        mixing /= np.linalg.norm(mixing, axis=0) / np.sqrt(2.0)  # sum of w_k sin(.) then has variance 1
        return cls(
            base=rng.uniform(0.2, 0.8, size=(n_materials, 3)).astype(np.float32),
            contrast=rng.uniform(0.15, 0.3, size=n_materials).astype(np.float32),
            offset=rng.uniform(0.0, 10.0, size=(n_materials, 3)),
            wave_vectors=(directions * (2 * np.pi / wavelengths)).astype(np.float32),
            phases=rng.uniform(0.0, 2 * np.pi, size=N_WAVES).astype(np.float32),
            mixing=mixing.astype(np.float32),
        )

    def albedo(self, points: np.ndarray, materials: np.ndarray) -> np.ndarray:
        """Colour [N, 3] float32 in [0, 1] of the surface points [N, 3] (m) with materials [N]."""
        shifted = (points + self.offset[materials]).astype(np.float32)
        # einsum rather than matmul: these thin products are faster without BLAS's threading
        waves = np.einsum("nd,dk->nk", shifted, self.wave_vectors)
        waves += self.phases
        np.sin(waves, out=waves)
        pattern = np.einsum("nk,kc->nc", waves, self.mixing)
        colour = self.base[materials] + self.contrast[materials, None] * np.tanh(GAIN * pattern)
        return np.clip(colour, 0.0, 1.0, out=colour)
