"""TUM RGB-D, in the layout of its official download.

    <seq>/rgb.txt, depth.txt     '#' comments, then "timestamp relative/path" lines
    <seq>/groundtruth.txt        "timestamp tx ty tz qx qy qz qw" (colour optical centre, OpenCV camera,
                                 quaternion scalar-last), about 100 Hz; pose.txt is read if it is missing
    depth PNG / 5000 = metres, 0 = missing

Frames are the colour images that have a depth image and a ground-truth pose within `max_dt`, thinned to
at most `frame_rate` per second. Poses stay in the motion-capture world frame (Co-SLAM; no re-basing).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from engine.data.bounds import published_bound
from engine.data.files import content_lines, read_float_rows, require_file
from engine.data.images import (
    DEPTH_SCALE,
    ImageSequence,
    Remap,
    image_size,
    resize_bilinear,
    resize_nearest,
    undistortion_map,
)
from engine.errors import DatasetError
from engine.data.sequence import Intrinsics, opencv_to_opengl

# TUM-published colour cameras; distortion in OpenCV order k1 k2 p1 p2 k3 (fr3 images need none).
CAMERAS = {
    "fr1": (Intrinsics(640, 480, 517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "fr2": (Intrinsics(640, 480, 520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "fr3": (Intrinsics(640, 480, 535.4, 539.2, 320.1, 247.6), ()),
}
MAX_DT = 0.08
FRAME_RATE = 32.0
CROP_SIZE = (384, 512)  # (H, W) the images are resized to, as Co-SLAM / NICE-SLAM
CROP_EDGE = 8


def detect_camera(name: str) -> str | None:
    """'fr1', 'fr2' or 'fr3' from a folder name such as rgbd_dataset_freiburg1_desk, else None."""
    match = re.search(r"(?:^|[^a-z])(?:freiburg|fr)([123])(?![0-9])", name.lower())
    return f"fr{match.group(1)}" if match else None


def read_file_list(path: Path) -> tuple[np.ndarray, list[Path]]:
    """Timestamps and absolute paths from a TUM rgb.txt / depth.txt; DatasetError naming a bad line."""
    require_file(path, "'timestamp relative/path' lines")
    times, files = [], []
    for number, text in content_lines(path):
        parts = text.split()
        try:
            if len(parts) != 2:
                raise ValueError
            times.append(float(parts[0]))
        except ValueError:
            raise DatasetError(
                f"{path}, line {number}: expected 'timestamp relative/path', got '{text[:80]}'"
            ) from None
        files.append(path.parent / parts[1])
    return _increasing(np.array(times), path), files


def read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Timestamps and [N, 4, 4] OpenGL c2w from "timestamp tx ty tz qx qy qz qw" lines (NaN = invalid)."""
    rows = read_float_rows(path, 8)
    times = _increasing(np.array([values[0] for _, values in rows]), path)
    poses = np.full((len(rows), 4, 4), np.nan)
    for n, (number, values) in enumerate(rows):
        translation, quat = np.array(values[1:4]), np.array(values[4:8])
        if not (np.isfinite(translation).all() and np.isfinite(quat).all()):
            continue
        if np.linalg.norm(quat) < 1e-8:
            raise DatasetError(f"{path}, line {number}: the quaternion qx qy qz qw is zero; expected a rotation")
        poses[n] = np.eye(4)
        poses[n, :3, :3] = Rotation.from_quat(quat).as_matrix()  # scalar-last (x, y, z, w), as TUM
        poses[n, :3, 3] = translation
    return times, opencv_to_opengl(poses)


def _increasing(times: np.ndarray, path: Path) -> np.ndarray:
    if len(times) == 0:
        raise DatasetError(f"{path}: no entries")
    if np.any(np.diff(times) < 0):
        line = int(np.argmax(np.diff(times) < 0)) + 2
        raise DatasetError(f"{path}: timestamps must not decrease (entry {line} goes back in time)")
    return times


def nearest(sorted_times: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Index of the nearest entry of `sorted_times` for every query (the earlier one on a tie)."""
    if len(sorted_times) == 1:
        return np.zeros(len(queries), dtype=np.int64)
    upper = np.clip(np.searchsorted(sorted_times, queries), 1, len(sorted_times) - 1)
    lower = upper - 1
    take_lower = np.abs(queries - sorted_times[lower]) <= np.abs(sorted_times[upper] - queries)
    return np.where(take_lower, lower, upper)


def associate(
    rgb_times: np.ndarray,
    depth_times: np.ndarray,
    gt_times: np.ndarray,
    max_dt: float = MAX_DT,
    frame_rate: float = FRAME_RATE,
) -> np.ndarray:
    """[M, 3] (rgb, depth, gt) indices: for each colour time the nearest depth and ground-truth entries,
    kept when both are strictly closer than `max_dt`; then a kept frame must come more than 1/frame_rate s
    after the previous kept one (the de-duplication of the reference implementation's loaders)."""
    depth_idx, gt_idx = nearest(depth_times, rgb_times), nearest(gt_times, rgb_times)
    close = (np.abs(depth_times[depth_idx] - rgb_times) < max_dt) & (np.abs(gt_times[gt_idx] - rgb_times) < max_dt)
    candidates = np.flatnonzero(close)
    kept: list[int] = []
    for i in candidates.tolist():
        if not kept or rgb_times[i] - rgb_times[kept[-1]] > 1.0 / frame_rate:
            kept.append(i)
    rows = np.array(kept, dtype=np.int64)
    return np.stack([rows, depth_idx[rows], gt_idx[rows]], axis=1) if len(rows) else np.zeros((0, 3), np.int64)


@dataclass
class TumSequence(ImageSequence):
    """Colour undistorted (when a distortion model is known), both resized to `crop_size`, then cropped."""

    undistort: Remap | None = None  # None = no undistortion
    crop_size: tuple[int, int] | None = CROP_SIZE
    crop_edge: int = CROP_EDGE

    def prepare(self, rgb, depth, clean):
        if self.undistort is not None:
            rgb = self.undistort.apply(rgb)
        if self.crop_size is not None:
            rgb = resize_bilinear(rgb, *self.crop_size, align_corners=True)
            depth = resize_nearest(depth, *self.crop_size)
        c = self.crop_edge
        height, width = depth.shape
        return rgb[c : height - c, c : width - c], depth[c : height - c, c : width - c], clean


def open_tum(
    seq_dir: Path,
    intrinsics: Intrinsics | None = None,
    distortion: tuple[float, ...] | None = None,
    max_dt: float = MAX_DT,
    frame_rate: float = FRAME_RATE,
    crop_size: tuple[int, int] | None = CROP_SIZE,
    crop_edge: int = CROP_EDGE,
) -> TumSequence:
    """Open one TUM RGB-D sequence folder (lazy frames; poses read now and converted to OpenGL).

    Camera: by default the TUM-published intrinsics and distortion of fr1/fr2/fr3, detected from the folder
    name; pass `intrinsics` (and `distortion`, k1 k2 p1 p2 k3, default none) for any other recording.
    Pre-processing, with the reference implementation's loader values as defaults: undistort the colour
    only (depth is never undistorted), resize colour (bilinear, align_corners=True) and depth (nearest) to `crop_size`
    (H, W) = (384, 512), scaling the intrinsics by the size ratio (0.8), then cut `crop_edge` = 8 pixels
    per side, shifting cx, cy by 8 (368x496 images). `crop_size=None, crop_edge=0` keeps the native images.
    Association: `max_dt` 0.08 s, `frame_rate` 32 (see `associate`).
    """
    seq_dir = Path(seq_dir)
    if intrinsics is None:
        camera = detect_camera(seq_dir.name)
        if camera is None:
            raise DatasetError(
                f"{seq_dir}: cannot tell the TUM camera (freiburg1/2/3) from the folder name; "
                "rename it as rgbd_dataset_freiburgN_... or pass intrinsics (and distortion)"
            )
        intrinsics, published_distortion = CAMERAS[camera]
        distortion = published_distortion if distortion is None else distortion
    distortion = tuple(distortion or ())

    rgb_times, rgb_files = read_file_list(seq_dir / "rgb.txt")
    depth_times, depth_files = read_file_list(seq_dir / "depth.txt")
    gt_file = seq_dir / "groundtruth.txt"
    if not gt_file.is_file() and (seq_dir / "pose.txt").is_file():
        gt_file = seq_dir / "pose.txt"
    gt_times, gt_c2w = read_groundtruth(gt_file)
    pairs = associate(rgb_times, depth_times, gt_times, max_dt, frame_rate)
    if len(pairs) == 0:
        raise DatasetError(
            f"{seq_dir}: no colour image in rgb.txt has a depth image in depth.txt and a pose in "
            f"{gt_file.name} within {max_dt} s; check that the three files belong together"
        )

    raw_size = (intrinsics.height, intrinsics.width)
    for path in (rgb_files[pairs[0, 0]], depth_files[pairs[0, 1]]):
        if image_size(path) != raw_size:
            h, w = image_size(path)
            raise DatasetError(
                f"{path}: image is {w}x{h} (WxH) but the camera intrinsics are for "
                f"{intrinsics.width}x{intrinsics.height}; pass the intrinsics of this recording"
            )
    height, width = crop_size if crop_size is not None else raw_size
    if not 0 <= crop_edge < min(height, width) / 2:
        raise DatasetError(f"crop_edge {crop_edge} must be >= 0 and leave pixels of the {width}x{height} images")
    sx, sy = width / intrinsics.width, height / intrinsics.height
    effective = Intrinsics(
        width=width - 2 * crop_edge,
        height=height - 2 * crop_edge,
        fx=intrinsics.fx * sx,
        fy=intrinsics.fy * sy,
        cx=intrinsics.cx * sx - crop_edge,
        cy=intrinsics.cy * sy - crop_edge,
    )
    undistort = (
        Remap(undistortion_map(intrinsics.matrix(), np.array(distortion), *raw_size), *raw_size)
        if any(distortion)
        else None
    )
    return TumSequence(
        name=seq_dir.name,
        format="tum",
        root=seq_dir,
        intrinsics=effective,
        gt_poses=gt_c2w[pairs[:, 2]],
        bound=published_bound("tum", seq_dir.name),
        timestamps=rgb_times[pairs[:, 0]],
        depth_scale=DEPTH_SCALE["tum"],
        extra={
            "marching_cubes_bound": published_bound("tum", seq_dir.name, "marching_cubes_bound"),
            "camera": intrinsics,
            "distortion": distortion,
        },
        rgb_paths=[rgb_files[i] for i in pairs[:, 0]],
        depth_paths=[depth_files[i] for i in pairs[:, 1]],
        rgb_size=raw_size,
        depth_size=raw_size,
        undistort=undistort,
        crop_size=crop_size,
        crop_edge=crop_edge,
    )
