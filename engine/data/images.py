"""Colour and depth images of every format's reader and writer: reading, writing, resizing, undistorting, and
the sequence of one image pair per frame.

Readers raise `DatasetError` naming the file; writers raise `ValueError` for arrays of the wrong shape.
Resizing and remapping are done in NumPy/SciPy so that OpenCV is not a dependency.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np

from engine.errors import DatasetError
from engine.data.sequence import Frame, Sequence

UINT16_MAX = 65535
# depth PNG value / scale = metres, per on-disk format (each dataset's published convention)
DEPTH_SCALE = {"replica": 6553.5, "neuralrgbd": 1000.0, "scannet": 1000.0, "tum": 5000.0}


def read_rgb(path: Path) -> np.ndarray:
    """Read a colour image as float32 [H, W, 3] in [0, 1] (grey is repeated, alpha dropped)."""
    image = _read_image(path)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise DatasetError(f"{path}: expected a colour image [H, W, 3], got an array of shape {image.shape}")
    if image.dtype != np.uint8:
        raise DatasetError(f"{path}: expected an 8-bit colour image, got {image.dtype}; re-export it as 8-bit")
    return image[:, :, :3].astype(np.float32) / 255.0


def read_depth(path: Path, scale: float) -> np.ndarray:
    """Read a 16-bit depth PNG as float32 metres (`value / scale`; 0 stays 0 = no measurement)."""
    image = _read_image(path)
    if image.ndim != 2 or image.dtype != np.uint16:
        raise DatasetError(
            f"{path}: expected a single-channel 16-bit depth PNG, got {image.dtype} of shape {image.shape}"
        )
    return image.astype(np.float32) / np.float32(scale)


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"{path}: image file is missing")
    try:
        return np.asarray(iio.imread(path, plugin="pillow"))  # every format here is PNG or JPEG
    except Exception as exc:  # imageio raises many types for corrupt files; all mean "unreadable"
        raise DatasetError(f"{path}: unreadable image ({exc}); replace or re-export this file") from exc


def rgb_to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Accept uint8 or float in [0, 1] colour [H, W, 3]; return uint8 (rounded, clipped)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"colour image must be [H, W, 3], got shape {rgb.shape}")
    if rgb.dtype == np.uint8:
        return rgb
    return np.clip(np.rint(rgb * 255.0), 0, 255).astype(np.uint8)


def write_rgb(path: Path, rgb: np.ndarray) -> None:
    """Write colour (uint8, or float in [0, 1]) as PNG or JPEG (quality 95), chosen by the suffix."""
    path.parent.mkdir(parents=True, exist_ok=True)
    options: dict[str, Any] = {"quality": 95} if path.suffix.lower() in (".jpg", ".jpeg") else {}
    iio.imwrite(path, rgb_to_uint8(rgb), **options)


def depth_to_uint16(depth: np.ndarray, scale: float) -> np.ndarray:
    """Metres -> uint16 `round(depth * scale)`, clipped to the PNG range; NaN, inf and <= 0 become 0 (invalid)."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth image must be [H, W], got shape {depth.shape}")
    valid = np.isfinite(depth) & (depth > 0)
    values = np.clip(np.rint(np.where(valid, depth, 0.0) * scale), 0, UINT16_MAX)
    return values.astype(np.uint16)


def write_depth(path: Path, depth: np.ndarray, scale: float) -> None:
    """Write depth in metres as a 16-bit PNG with the given scale (see `depth_to_uint16`)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, depth_to_uint16(depth, scale))


def resize_bilinear(image: np.ndarray, height: int, width: int, align_corners: bool = False) -> np.ndarray:
    """Bilinear resize of [H, W] or [H, W, C] to (height, width), without anti-aliasing.

    `align_corners=False` maps pixel centres as OpenCV's INTER_LINEAR does (the loaders' cv2.resize);
    `align_corners=True` maps the corner pixels onto each other (torch's align_corners=True, used for TUM).
    """
    r0, r1, wr = _neighbours(_source_coordinates(image.shape[0], height, align_corners), image.shape[0])
    c0, c1, wc = _neighbours(_source_coordinates(image.shape[1], width, align_corners), image.shape[1])
    extra = (None,) * (image.ndim - 2)  # broadcast the weights over channels
    data = image.astype(np.float32, copy=False)
    rows = data[r0] * (1 - wr)[(slice(None), None, *extra)] + data[r1] * wr[(slice(None), None, *extra)]
    return rows[:, c0] * (1 - wc)[(None, slice(None), *extra)] + rows[:, c1] * wc[(None, slice(None), *extra)]


def resize_nearest(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Nearest-neighbour resize with torch's 'nearest' rule (source index floor(dst * in / out))."""
    rows = np.minimum((np.arange(height) * (image.shape[0] / height)).astype(np.int64), image.shape[0] - 1)
    cols = np.minimum((np.arange(width) * (image.shape[1] / width)).astype(np.int64), image.shape[1] - 1)
    return image[rows][:, cols]


def _source_coordinates(size_in: int, size_out: int, align_corners: bool) -> np.ndarray:
    dst = np.arange(size_out, dtype=np.float64)
    if align_corners:
        return dst * ((size_in - 1) / (size_out - 1)) if size_out > 1 else np.zeros(1)
    return np.clip((dst + 0.5) * (size_in / size_out) - 0.5, 0.0, None)


def _neighbours(coords: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lower = np.minimum(np.floor(coords).astype(np.int64), size - 1)
    upper = np.minimum(lower + 1, size - 1)
    return lower, upper, (coords - lower).astype(np.float32)


def undistortion_map(matrix: np.ndarray, distortion: np.ndarray, height: int, width: int) -> np.ndarray:
    """Source pixel coordinates [2, H, W] (row, col) for undistorting with OpenCV's model and new K = K.

    For each output pixel the normalised point is distorted with (k1, k2, p1, p2, k3) and projected back,
    which is what cv2.undistort does before sampling bilinearly.
    """
    k1, k2, p1, p2, k3 = (list(distortion) + [0.0] * 5)[:5]
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    x, y = (u - cx) / fx, (v - cy) / fy
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fy * yd + cy, fx * xd + cx])


class Remap:
    """Bilinear sampling of [H, W, C] images at fixed source coordinates [2, h, w] (row, col) -> [h, w, C].

    Neighbours outside the image count as 0 (OpenCV's constant border), so samples beyond the edge come
    out black. The indices and weights are computed once, so applying it to every frame is cheap.
    """

    def __init__(self, source: np.ndarray, height: int, width: int):
        r0, c0 = np.floor(source[0]).astype(np.int64), np.floor(source[1]).astype(np.int64)
        wr, wc = source[0] - r0, source[1] - c0
        self.size, self.out_shape = (height, width), source.shape[1:]
        indices, weights = [], []
        for dr, dc, weight in (
            (0, 0, (1 - wr) * (1 - wc)),
            (0, 1, (1 - wr) * wc),
            (1, 0, wr * (1 - wc)),
            (1, 1, wr * wc),
        ):
            r, c = r0 + dr, c0 + dc
            inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
            indices.append((np.clip(r, 0, height - 1) * width + np.clip(c, 0, width - 1)).ravel())
            weights.append((weight * inside).astype(np.float32).ravel()[:, None])
        self.indices, self.weights = indices, weights

    def apply(self, image: np.ndarray) -> np.ndarray:
        if image.shape[:2] != self.size:
            raise ValueError(f"this remap is for {self.size} images, got {image.shape[:2]}")
        flat = image.reshape(self.size[0] * self.size[1], -1).astype(np.float32, copy=False)
        out = sum(np.take(flat, idx, axis=0) * w for idx, w in zip(self.indices, self.weights))
        return out.reshape(*self.out_shape, *image.shape[2:])


@dataclass
class ImageSequence(Sequence):
    """A sequence backed by one colour and one depth file per frame (plus optional clean depth files).

    Every frame must match the first frame's colour size `rgb_size` and depth size `depth_size` (H, W);
    formats that transform images (resize, crop, undistort) override `prepare`.
    """

    rgb_paths: list[Path] = field(default_factory=list)
    depth_paths: list[Path] = field(default_factory=list)
    clean_depth_paths: list[Path] | None = None
    rgb_size: tuple[int, int] = (0, 0)
    depth_size: tuple[int, int] = (0, 0)

    def frame(self, i: int) -> Frame:
        rgb = self._checked(read_rgb(self.rgb_paths[i]), self.rgb_paths[i], self.rgb_size, "colour")
        depth = self._checked(
            read_depth(self.depth_paths[i], self.depth_scale), self.depth_paths[i], self.depth_size, "depth"
        )
        clean = None
        if self.clean_depth_paths is not None:
            path = self.clean_depth_paths[i]
            clean = self._checked(read_depth(path, self.depth_scale), path, self.depth_size, "depth")
        rgb, depth, clean = self.prepare(rgb, depth, clean)
        timestamp = None if self.timestamps is None else float(self.timestamps[i])
        return Frame(index=i, rgb=rgb, depth=depth, c2w=self.pose_or_none(i), clean_depth=clean, timestamp=timestamp)

    def prepare(self, rgb: np.ndarray, depth: np.ndarray, clean: np.ndarray | None):
        """Turn the file images into the frame the engine sees (identity here)."""
        return rgb, depth, clean

    def _checked(self, image: np.ndarray, path: Path, size: tuple[int, int], kind: str) -> np.ndarray:
        if image.shape[:2] != tuple(size):
            raise DatasetError(
                f"{path}: {kind} image is {image.shape[1]}x{image.shape[0]} (WxH) but this sequence's {kind} "
                f"images are {size[1]}x{size[0]} (the first frame's size); every frame must have the same size"
            )
        return image


def image_size(path: Path) -> tuple[int, int]:
    """(H, W) of an image file, reading it fully (a cheap check done once per sequence at open time)."""
    return _read_image(path).shape[:2]
