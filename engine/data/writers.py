"""Write RGB-D sequences in the on-disk layouts the readers load (Replica, NeuralRGBD, ScanNet, TUM).

Inputs are in the internal convention of `engine.data.sequence`: colour [H, W, 3] float in [0, 1] or uint8,
depth [H, W] metres (0, NaN, inf = no measurement), c2w [N, 4, 4] OpenGL camera-to-world (NaN or inf =
no ground truth). Depth PNGs are uint16 `round(depth * scale)` clipped to 65535, 0 = invalid.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence as ArraySequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from engine.data.files import invalid_to_nan, write_matrix_rows
from engine.data.images import DEPTH_SCALE, write_depth, write_rgb
from engine.data.sequence import Intrinsics, opencv_to_opengl


def write_replica(
    root: Path,
    scene: str,
    rgbs: ArraySequence[np.ndarray],
    depths: ArraySequence[np.ndarray],
    c2ws: np.ndarray,
    intrinsics: Intrinsics,
    mesh_path: Path | None = None,
) -> Path:
    """Write `<root>/<scene>/results/frame%06d.jpg, depth%06d.png`, `traj.txt` (OpenCV, 16 floats per line),
    `<root>/cam_params.json` and (optionally) the mesh as `<root>/<scene>_mesh.ply`. Returns the scene dir.

    Scenes sharing a root share cam_params.json, so a root that already holds other intrinsics is refused.
    """
    c2ws = _check_frames(rgbs, depths, c2ws, intrinsics)
    root = Path(root)
    params_path = root / "cam_params.json"
    camera = {
        "w": intrinsics.width,
        "h": intrinsics.height,
        "fx": intrinsics.fx,
        "fy": intrinsics.fy,
        "cx": intrinsics.cx,
        "cy": intrinsics.cy,
        "scale": DEPTH_SCALE["replica"],
    }
    if params_path.is_file() and json.loads(params_path.read_text()).get("camera") != camera:
        raise ValueError(f"{params_path} holds other intrinsics than this scene's; write it under another root")
    scene_dir = root / scene
    results = scene_dir / "results"
    for i, (rgb, depth) in enumerate(zip(rgbs, depths)):
        write_rgb(results / f"frame{i:06d}.jpg", rgb)
        write_depth(results / f"depth{i:06d}.png", depth, DEPTH_SCALE["replica"])
    rows = opencv_to_opengl(c2ws).reshape(len(c2ws), 16)
    (scene_dir / "traj.txt").write_text("".join(" ".join(repr(float(v)) for v in row) + "\n" for row in rows))
    params_path.write_text(json.dumps({"camera": camera}, indent=2) + "\n")
    if mesh_path is not None:
        shutil.copyfile(mesh_path, root / f"{scene}_mesh.ply")
    return scene_dir


def write_neuralrgbd(
    scene_dir: Path,
    rgbs: ArraySequence[np.ndarray],
    depths: ArraySequence[np.ndarray],
    c2ws: np.ndarray,
    intrinsics: Intrinsics,
    clean_depths: ArraySequence[np.ndarray] | None = None,
    mesh_path: Path | None = None,
) -> Path:
    """Write `images/img%d.png`, `depth_filtered/depth%d.png` (the input depth), `depth/depth%d.png` (the
    clean depth, only when given), `focal.txt`, `poses.txt` (OpenGL, 4 lines per matrix, NaN blocks for
    missing ground truth) and `gt_mesh.ply`. Returns the scene dir.

    The format stores only one focal length, so fx must equal fy and (cx, cy) must be (W/2, H/2).
    """
    c2ws = _check_frames(rgbs, depths, c2ws, intrinsics)
    if intrinsics.fx != intrinsics.fy or (intrinsics.cx, intrinsics.cy) != (
        intrinsics.width / 2,
        intrinsics.height / 2,
    ):
        raise ValueError(
            f"NeuralRGBD stores one focal length with the principal point at the image centre: need fx == fy "
            f"and (cx, cy) == ({intrinsics.width / 2}, {intrinsics.height / 2}), got {intrinsics}"
        )
    if clean_depths is not None and len(clean_depths) != len(depths):
        raise ValueError(f"got {len(clean_depths)} clean depth images for {len(depths)} frames")
    scene_dir = Path(scene_dir)
    scale = DEPTH_SCALE["neuralrgbd"]
    for i, (rgb, depth) in enumerate(zip(rgbs, depths)):
        write_rgb(scene_dir / "images" / f"img{i}.png", rgb)
        write_depth(scene_dir / "depth_filtered" / f"depth{i}.png", depth, scale)
        if clean_depths is not None:
            write_depth(scene_dir / "depth" / f"depth{i}.png", clean_depths[i], scale)
    (scene_dir / "focal.txt").write_text(f"{float(intrinsics.fx)!r}\n")
    write_matrix_rows(scene_dir / "poses.txt", c2ws)
    if mesh_path is not None:
        shutil.copyfile(mesh_path, scene_dir / "gt_mesh.ply")
    return scene_dir


def write_scannet(
    scene_dir: Path,
    rgbs: ArraySequence[np.ndarray],
    depths: ArraySequence[np.ndarray],
    c2ws: np.ndarray,
    intrinsics: Intrinsics,
) -> Path:
    """Write the SensReader export: `color/%d.jpg` (any size; the reader resizes it to the depth size),
    `depth/%d.png` (mm), `pose/%d.txt` (OpenCV, all -inf for missing ground truth, as ScanNet marks it) and
    `intrinsic/intrinsic_depth.txt` (4x4). `intrinsics` are the depth camera's. Returns the scene dir.
    """
    c2ws = _check_frames(rgbs, depths, c2ws, intrinsics, check_rgb_size=False)
    scene_dir = Path(scene_dir)
    for i, (rgb, depth, c2w) in enumerate(zip(rgbs, depths, opencv_to_opengl(c2ws))):
        write_rgb(scene_dir / "color" / f"{i}.jpg", rgb)
        write_depth(scene_dir / "depth" / f"{i}.png", depth, DEPTH_SCALE["scannet"])
        write_matrix_rows(
            scene_dir / "pose" / f"{i}.txt", (c2w if np.isfinite(c2w).all() else np.full((4, 4), -np.inf))[None]
        )
    matrix = np.eye(4)
    matrix[:3, :3] = intrinsics.matrix()
    write_matrix_rows(scene_dir / "intrinsic" / "intrinsic_depth.txt", matrix[None])
    return scene_dir


def write_tum(
    seq_dir: Path,
    rgbs: ArraySequence[np.ndarray],
    depths: ArraySequence[np.ndarray],
    rgb_times: ArraySequence[float],
    depth_times: ArraySequence[float],
    gt_c2ws: np.ndarray,
    gt_times: ArraySequence[float],
) -> Path:
    """Write a TUM RGB-D sequence: `rgb/<t>.png`, `depth/<t>.png` (value / 5000 = metres), `rgb.txt`,
    `depth.txt` and `groundtruth.txt` ("timestamp tx ty tz qx qy qz qw", OpenCV camera, quaternion x y z w).

    Colour, depth and ground truth have their own clocks, as in the real recordings; the reader associates
    them. Returns the sequence dir.
    """
    if len(rgbs) != len(rgb_times) or len(depths) != len(depth_times) or len(gt_c2ws) != len(gt_times):
        raise ValueError("every colour image, depth image and ground-truth pose needs exactly one timestamp")
    seq_dir = Path(seq_dir)
    rgb_lines, depth_lines = [], []
    for rgb, t in zip(rgbs, rgb_times):
        write_rgb(seq_dir / "rgb" / f"{t:.6f}.png", rgb)
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
    for depth, t in zip(depths, depth_times):
        write_depth(seq_dir / "depth" / f"{t:.6f}.png", depth, DEPTH_SCALE["tum"])
        depth_lines.append(f"{t:.6f} depth/{t:.6f}.png")
    _write_tum_list(seq_dir / "rgb.txt", "color images", "timestamp filename", rgb_lines)
    _write_tum_list(seq_dir / "depth.txt", "depth maps", "timestamp filename", depth_lines)
    gt_lines = []
    for c2w, t in zip(opencv_to_opengl(np.asarray(gt_c2ws, dtype=np.float64)), gt_times):
        if np.isfinite(c2w).all():
            quat = Rotation.from_matrix(c2w[:3, :3]).as_quat()  # scalar-last x y z w, as TUM stores it
            values = [*c2w[:3, 3], *quat]
        else:
            values = [np.nan] * 7
        gt_lines.append(f"{t:.6f} " + " ".join(repr(float(v)) for v in values))
    _write_tum_list(seq_dir / "groundtruth.txt", "ground truth trajectory", "timestamp tx ty tz qx qy qz qw", gt_lines)
    return seq_dir


def _write_tum_list(path: Path, what: str, columns: str, lines: list[str]) -> None:
    header = [f"# {what}", f"# file: '{path.parent.name}'", f"# {columns}"]
    path.write_text("\n".join(header + lines) + "\n")


def _check_frames(rgbs, depths, c2ws, intrinsics: Intrinsics, check_rgb_size: bool = True) -> np.ndarray:
    c2ws = np.asarray(c2ws, dtype=np.float64)
    if c2ws.ndim != 3 or c2ws.shape[1:] != (4, 4):
        raise ValueError(f"c2ws must be [N, 4, 4], got shape {c2ws.shape}")
    if not len(rgbs) == len(depths) == len(c2ws):
        raise ValueError(
            f"got {len(rgbs)} colour images, {len(depths)} depth images and {len(c2ws)} poses; "
            "every frame needs one of each"
        )
    size = (intrinsics.height, intrinsics.width)
    for i, (rgb, depth) in enumerate(zip(rgbs, depths)):
        if np.shape(depth) != size or (check_rgb_size and np.shape(rgb)[:2] != size):
            raise ValueError(
                f"frame {i}: colour {np.shape(rgb)} / depth {np.shape(depth)} do not match the "
                f"intrinsics' image size {intrinsics.width}x{intrinsics.height} (WxH)"
            )
    return invalid_to_nan(c2ws)
