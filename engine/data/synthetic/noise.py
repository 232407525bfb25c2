"""A Kinect-like depth sensor model for the `practical` scenes (the artefacts NeuralRGBD simulates).

Applied to a clean z-depth image, in this order:
1. axial Gaussian noise growing with the square of depth: sigma(z) = SIGMA_BASE + SIGMA_QUAD (z - 0.4)^2
   (the fit of Nguyen, Izadi and Lovell 2012 for the Kinect: 1.2 mm + 1.9 mm / m^2);
2. disparity quantisation of a structured-light sensor, d = f b / z rounded to 1/8 pixel, with the
   Kinect's f = 580 px and b = 7.5 cm: steps of about z^2 / 348 m (1.2 cm at 2 m);
3. dropouts (0 = no measurement): every pixel on the far side of a depth discontinuity (a 4-neighbour
   more than EDGE_JUMP * z nearer: the shadow a structured-light sensor has behind an occluding edge),
   each pixel next to one with probability EDGE_SPREAD_P unless it is on the near side (so thin
   foreground structures survive, as they do on real sensors), every pixel beyond FAR_RANGE, and a few
   elliptical holes per frame (specular or absorbing patches).
Colour gets mild Gaussian noise (COLOUR_SIGMA) for the same scenes.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

SIGMA_BASE = 0.0012  # m
SIGMA_QUAD = 0.0019  # m / m^2
FOCAL_BASELINE = 580.0 * 0.075  # px * m: disparity (px) = FOCAL_BASELINE / z
SUBPIXEL = 8  # disparity resolution 1/8 pixel
EDGE_JUMP = 0.05  # relative depth jump that marks a discontinuity
EDGE_SPREAD_P = 0.5
FAR_RANGE = 4.0  # m
HOLES_PER_FRAME = 2.0  # Poisson mean
HOLE_RADIUS = (0.02, 0.06)  # semi-axes as fractions of the image width
COLOUR_SIGMA = 0.01


def depth_sigma(z: np.ndarray) -> np.ndarray:
    """Standard deviation (m) of the axial noise at depth z (m)."""
    return SIGMA_BASE + SIGMA_QUAD * (z - 0.4) ** 2


def quantise_disparity(z: np.ndarray) -> np.ndarray:
    """Depth after rounding its disparity to 1/SUBPIXEL pixel (0 stays 0)."""
    valid = z > 0
    steps = np.rint(SUBPIXEL * FOCAL_BASELINE / np.where(valid, z, 1.0))
    return np.where(valid & (steps > 0), SUBPIXEL * FOCAL_BASELINE / np.maximum(steps, 1.0), 0.0)


def edge_masks(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(far side, near side) of depth discontinuities: pixels with a 4-neighbour more than EDGE_JUMP * z
    nearer, respectively farther, than themselves."""
    padded = np.pad(z, 1, mode="edge")
    neighbours = np.stack([padded[:-2, 1:-1], padded[2:, 1:-1], padded[1:-1, :-2], padded[1:-1, 2:]])
    jump = EDGE_JUMP * z
    # np.asarray: numpy's stubs type .any(axis=...) as maybe a scalar; over axis 0 of [4, H, W] it is [H, W]
    return np.asarray((neighbours < z - jump).any(axis=0)), np.asarray((neighbours > z + jump).any(axis=0))


def hole_mask(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A few random axis-aligned elliptical holes."""
    height, width = shape
    rows, cols = np.ogrid[:height, :width]
    holes = np.zeros(shape, dtype=bool)
    for _ in range(rng.poisson(HOLES_PER_FRAME)):
        centre_row, centre_col = rng.uniform(0, height), rng.uniform(0, width)
        semi_row, semi_col = rng.uniform(*HOLE_RADIUS, size=2) * width
        holes |= ((rows - centre_row) / semi_row) ** 2 + ((cols - centre_col) / semi_col) ** 2 <= 1.0
    return holes


def noisy_depth(clean: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Sensor depth [H, W] float32 (0 = no measurement) from a clean z-depth image (0 = no hit)."""
    clean = clean.astype(np.float64)
    valid = clean > 0
    z = clean + depth_sigma(clean) * rng.standard_normal(clean.shape)
    z = quantise_disparity(np.where(valid, np.maximum(z, 1e-3), 0.0))
    far_side, near_side = edge_masks(clean)
    spread = ndimage.binary_dilation(far_side) & ~near_side & (rng.random(clean.shape) < EDGE_SPREAD_P)
    dropped = far_side | spread | (clean > FAR_RANGE) | hole_mask(clean.shape, rng)
    return np.where(dropped | ~valid, 0.0, z).astype(np.float32)


def noisy_colour(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Colour [H, W, 3] with mild Gaussian sensor noise, clipped to [0, 1]."""
    return np.clip(rgb + COLOUR_SIGMA * rng.standard_normal(rgb.shape), 0.0, 1.0).astype(np.float32)
