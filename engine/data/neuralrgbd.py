"""NeuralRGBD synthetic scenes as their authors publish them (the paper's Practical scenario, section 3.4).

<scene>/images/img0.png ...            colour (names not zero-padded: natural sort)
<scene>/depth_filtered/depth0.png ...  input depth (what the system sees), PNG / 1000 = metres
<scene>/depth/depth0.png ...           clean ground-truth depth -> Frame.clean_depth (optional folder)
<scene>/poses.txt                      4 lines of 4 floats per frame, c2w, already OpenGL; NaN blocks = invalid
<scene>/focal.txt                      one float: fx = fy; the principal point is the image centre
<scene>/gt_mesh.ply                    ground-truth mesh
<scene>/gt_mesh_cull_virt_cams.ply     optional: the ground truth culled with virtual cameras, which the
                                       paper's practical numbers are scored against (the `paper` protocol)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from engine.data.bounds import published_bound
from engine.data.files import (
    check_counts,
    invalid_to_nan,
    listing,
    natural_key,
    read_float_rows,
    require_dir,
    require_file,
)
from engine.data.images import DEPTH_SCALE, ImageSequence, image_size
from engine.errors import DatasetError
from engine.data.sequence import Intrinsics

PAPER_GT_MESH = "gt_mesh_cull_virt_cams.ply"
PAPER_GT_MESH_SOURCE = (
    "the evaluation data of neural_slam_eval (its eval_data release, SyntheticRGBD/{scene}/gt_mesh_cull_virt_cams.ply)"
)


def read_focal(path: Path) -> float:
    """The single focal length in focal.txt; DatasetError if it is not exactly one positive number."""
    text = require_file(path, "one number: the focal length in pixels").read_text().split()
    try:
        (focal,) = [float(t) for t in text]
    except ValueError:
        raise DatasetError(
            f"{path}: expected exactly one number (the focal length in pixels), got '{' '.join(text)[:80]}'"
        ) from None
    if not np.isfinite(focal) or focal <= 0:
        raise DatasetError(f"{path}: the focal length must be a positive number, got {focal}")
    return focal


def read_pose_blocks(path: Path) -> np.ndarray:
    """[N, 4, 4] matrices from 4N lines of 4 numbers; a block holding NaN or inf becomes all-NaN."""
    rows = read_float_rows(path, 4)
    if len(rows) % 4:
        raise DatasetError(
            f"{path}: found {len(rows)} pose lines; expected 4 lines (one 4x4 matrix) per frame, "
            f"the last block starting at line {rows[len(rows) - len(rows) % 4][0]} is incomplete"
        )
    return invalid_to_nan(np.array([values for _, values in rows], dtype=np.float64).reshape(-1, 4, 4))


def open_neuralrgbd(scene_dir: Path) -> ImageSequence:
    """Open one NeuralRGBD scene folder (lazy frames; poses read now, used as they are: OpenGL)."""
    scene_dir = Path(scene_dir)
    rgb_paths = listing(require_dir(scene_dir / "images", "images/img*.png"), "*.png", natural_key)
    depth_paths = listing(require_dir(scene_dir / "depth_filtered", "depth_filtered/depth*.png"), "*.png", natural_key)
    clean_dir = scene_dir / "depth"
    clean_paths = listing(clean_dir, "*.png", natural_key) if clean_dir.is_dir() else None
    poses_file = scene_dir / "poses.txt"
    gt_poses = read_pose_blocks(poses_file)
    counts = {
        f"{scene_dir / 'images'}": len(rgb_paths),
        f"{scene_dir / 'depth_filtered'}": len(depth_paths),
        f"{poses_file} (4-line blocks)": len(gt_poses),
    }
    if clean_paths is not None:
        counts[str(clean_dir)] = len(clean_paths)
    check_counts(counts)

    height, width = image_size(rgb_paths[0])
    if image_size(depth_paths[0]) != (height, width):
        h, w = image_size(depth_paths[0])
        raise DatasetError(
            f"{depth_paths[0]}: depth is {w}x{h} (WxH) but the colour image {rgb_paths[0]} is "
            f"{width}x{height}; this format needs depth and colour of the same size"
        )
    focal = read_focal(scene_dir / "focal.txt")
    intrinsics = Intrinsics(width=width, height=height, fx=focal, fy=focal, cx=width / 2, cy=height / 2)
    mesh = scene_dir / "gt_mesh.ply"
    return ImageSequence(
        name=scene_dir.name,
        format="neuralrgbd",
        root=scene_dir,
        intrinsics=intrinsics,
        gt_poses=gt_poses,
        bound=published_bound("neuralrgbd", scene_dir.name),
        gt_mesh_path=mesh,
        paper_gt_mesh_path=scene_dir / PAPER_GT_MESH,
        depth_scale=DEPTH_SCALE["neuralrgbd"],
        extra={
            "marching_cubes_bound": published_bound("neuralrgbd", scene_dir.name, "marching_cubes_bound"),
            "paper_gt_mesh_source": PAPER_GT_MESH_SOURCE.format(scene=scene_dir.name),
        },
        rgb_paths=rgb_paths,
        depth_paths=depth_paths,
        clean_depth_paths=clean_paths,
        rgb_size=(height, width),
        depth_size=(height, width),
    )
