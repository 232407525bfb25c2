"""ScanNet v2 as exported by the official SensReader.

    <scene>/color/<i>.jpg         colour (1296x968), resized bilinearly to the depth size
    <scene>/depth/<i>.png         depth, PNG / 1000 = metres (640x480)
    <scene>/pose/<i>.txt          4x4 c2w, OpenCV convention; -inf entries = invalid ground truth
    <scene>/intrinsic/intrinsic_depth.txt   4x4, the depth camera's K in the top-left 3x3

Files are ordered by the integer value of their basename. NICE-SLAM's `<scene>/frames/...` layout is also
accepted. `crop_edge` pixels (10 by default, as Co-SLAM) are cut from every side and cx, cy shift by it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.data.bounds import published_bound
from engine.data.files import check_counts, integer_stem, invalid_to_nan, listing, read_matrix_file, require_dir
from engine.data.images import DEPTH_SCALE, ImageSequence, image_size, resize_bilinear
from engine.errors import DatasetError
from engine.data.sequence import Intrinsics, opencv_to_opengl

DEFAULT_CROP_EDGE = 10


@dataclass
class ScanNetSequence(ImageSequence):
    """Colour resized to the depth size, then both cropped by `crop_edge` pixels per side."""

    crop_edge: int = DEFAULT_CROP_EDGE

    def prepare(self, rgb, depth, clean):
        height, width = self.depth_size
        if rgb.shape[:2] != (height, width):
            rgb = resize_bilinear(rgb, height, width)
        c = self.crop_edge
        return rgb[c : height - c, c : width - c], depth[c : height - c, c : width - c], clean


def open_scannet(scene_dir: Path, crop_edge: int = DEFAULT_CROP_EDGE) -> ScanNetSequence:
    """Open one exported ScanNet scene (lazy frames; poses read now and converted to OpenGL)."""
    scene_dir = Path(scene_dir)
    base = scene_dir / "frames" if (scene_dir / "frames" / "color").is_dir() else scene_dir
    folders = {
        name: require_dir(base / name, f"{name}/ from the SensReader export") for name in ("color", "depth", "pose")
    }
    rgb_paths = listing(folders["color"], "*.jpg", integer_stem)
    depth_paths = listing(folders["depth"], "*.png", integer_stem)
    pose_paths = listing(folders["pose"], "*.txt", integer_stem)
    check_counts(
        {
            str(folders[name]): len(paths)
            for name, paths in (("color", rgb_paths), ("depth", depth_paths), ("pose", pose_paths))
        }
    )
    for rgb, depth, pose in zip(rgb_paths, depth_paths, pose_paths):
        if not integer_stem(rgb) == integer_stem(depth) == integer_stem(pose):
            raise DatasetError(
                f"frame numbers do not line up: {rgb}, {depth} and {pose} are at the same "
                "position; every frame needs color/<i>.jpg, depth/<i>.png and pose/<i>.txt"
            )
    gt_poses = opencv_to_opengl(invalid_to_nan(np.stack([read_matrix_file(p) for p in pose_paths])))

    k_path = base / "intrinsic" / "intrinsic_depth.txt"
    k = read_matrix_file(k_path)
    if not (np.isfinite(k).all() and k[0, 0] > 0 and k[1, 1] > 0):
        raise DatasetError(f"{k_path}: expected a camera matrix with positive focal lengths, got {k[:3, :3].tolist()}")
    height, width = image_size(depth_paths[0])
    if not 0 <= crop_edge < min(height, width) / 2:
        raise DatasetError(
            f"crop_edge {crop_edge} must be >= 0 and leave pixels of the {width}x{height} depth "
            f"images in {folders['depth']}"
        )
    intrinsics = Intrinsics(
        width=width - 2 * crop_edge,
        height=height - 2 * crop_edge,
        fx=float(k[0, 0]),
        fy=float(k[1, 1]),
        cx=float(k[0, 2]) - crop_edge,
        cy=float(k[1, 2]) - crop_edge,
    )
    return ScanNetSequence(
        name=scene_dir.name,
        format="scannet",
        root=scene_dir,
        intrinsics=intrinsics,
        gt_poses=gt_poses,
        bound=published_bound("scannet", scene_dir.name),
        depth_scale=DEPTH_SCALE["scannet"],
        extra={"marching_cubes_bound": published_bound("scannet", scene_dir.name, "marching_cubes_bound")},
        rgb_paths=rgb_paths,
        depth_paths=depth_paths,
        rgb_size=image_size(rgb_paths[0]),
        depth_size=(height, width),
        crop_edge=crop_edge,
    )
