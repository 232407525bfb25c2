"""The scene box a run uses: the config's, else the sequence's published one, else an estimate.

The estimate back-projects the depth of a subset of frames with their poses (ground truth, or the given
poses in mapping mode), takes robust percentiles of the points and the camera centres per axis (so a
few depth outliers do not blow the box up) and adds a margin.
"""

from __future__ import annotations

import numpy as np

from engine.errors import DatasetError
from engine.data.sequence import Sequence

ESTIMATE_FRAMES = 20  # frames back-projected, spread evenly over the sequence
PIXEL_STRIDE = 4  # every 4th pixel per axis is enough for percentiles
PERCENTILES = (0.5, 99.5)
MARGIN_M = 0.2  # room beyond the observed surfaces (truncation band, unobserved but nearby geometry)


def estimate_bound(
    sequence: Sequence, frames: np.ndarray, poses: np.ndarray, count: int = ESTIMATE_FRAMES
) -> np.ndarray:
    """[3, 2] box around the back-projected depth of up to `count` of the frames [M] with poses [M, 4, 4]."""
    usable = np.flatnonzero(np.isfinite(poses).all(axis=(1, 2)))
    if len(usable) == 0:
        raise DatasetError(
            f"{sequence.root}: cannot estimate a scene bound without any valid pose; set bound in the config"
        )
    picked = usable[np.unique(np.linspace(0, len(usable) - 1, min(count, len(usable))).round().astype(int))]
    directions = sequence.intrinsics.camera_directions()[::PIXEL_STRIDE, ::PIXEL_STRIDE].reshape(-1, 3)
    clouds = [poses[usable][:, :3, 3]]
    for i in picked:
        depth = sequence.frame(int(frames[i])).depth[::PIXEL_STRIDE, ::PIXEL_STRIDE].reshape(-1)
        has_depth = depth > 0
        camera_points = directions[has_depth] * depth[has_depth, None]  # |z| = 1, so this is z-depth
        clouds.append(camera_points @ poses[i][:3, :3].T + poses[i][:3, 3])
    points = np.concatenate(clouds)
    low, high = np.percentile(points, PERCENTILES, axis=0)
    return np.stack([low - MARGIN_M, high + MARGIN_M], axis=1)


def scene_bound(
    sequence: Sequence, override: list[list[float]] | None, frames: np.ndarray, poses: np.ndarray
) -> tuple[np.ndarray, str]:
    """(bound [3, 2] float64, where it came from: 'config' | 'published' | 'estimated').

    frames [M] and poses [M, 4, 4] are the processed frames and the poses used for the estimate.
    """
    if override is not None:
        return np.asarray(override, dtype=np.float64), "config"
    if sequence.bound is not None:
        return np.asarray(sequence.bound, dtype=np.float64), "published"
    return estimate_bound(sequence, frames, poses), "estimated"
