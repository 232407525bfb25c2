"""Small RGB-D sequences with known content, written by the tests themselves."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from engine.data.sequence import Intrinsics

# cx, cy deliberately non-integer: readers must keep intrinsics exactly as given (no flooring)
SMALL_K = Intrinsics(width=16, height=12, fx=11.5, fy=12.25, cx=7.5, cy=5.75)


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    """[n, 4, 4] OpenGL camera-to-world matrices with random rotations and translations."""
    rng = np.random.default_rng(seed)
    c2w = np.tile(np.eye(4), (n, 1, 1))
    c2w[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    c2w[:, :3, 3] = rng.uniform(-2, 2, size=(n, 3))
    return c2w


def coded_depths(n: int, height: int, width: int, scale: float) -> list[np.ndarray]:
    """Depth images whose values are exact multiples of 1/scale, different per frame and pixel (frame i
    holds (i + 1) * 0.25 m plus a per-pixel ramp), so a reader's output can be compared exactly."""
    ramp = np.arange(height * width).reshape(height, width)
    return [((i + 1) * round(0.25 * scale) + ramp) / scale for i in range(n)]


def flat_colours(n: int, height: int, width: int) -> list[np.ndarray]:
    """Frames of one uint8 colour each (survives JPEG and resizing up to +/-1 grey level)."""
    return [np.full((height, width, 3), (20 * i + 10, 200 - 15 * i, 90 + 7 * i), dtype=np.uint8) for i in range(n)]
