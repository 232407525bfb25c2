"""Replica in the layout of NICE-SLAM's rendered sequences (the paper's Lab scenario, section 3.4).

<root>/cam_params.json            optional {"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}
<root>/<scene>_mesh.ply           ground-truth mesh
<root>/<scene>/results/frame000000.jpg, depth000000.png, ...   depth PNG / scale (6553.5) = metres
<root>/<scene>/traj.txt           one row-major 4x4 c2w per line (16 floats), OpenCV convention
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from engine.data.bounds import published_bound
from engine.data.files import check_counts, invalid_to_nan, listing, read_float_rows, require_dir
from engine.data.images import DEPTH_SCALE, ImageSequence, image_size
from engine.errors import DatasetError
from engine.data.sequence import Intrinsics, opencv_to_opengl

# The published Replica camera (NICE-SLAM / Co-SLAM YAML), used as given: no flooring of cx, cy.
PUBLISHED_INTRINSICS = Intrinsics(width=1200, height=680, fx=600.0, fy=600.0, cx=599.5, cy=339.5)


def read_cam_params(path: Path) -> tuple[Intrinsics, float]:
    """Intrinsics and depth scale from a Replica cam_params.json; DatasetError naming the missing key."""
    try:
        camera = json.loads(path.read_text())["camera"]
        intrinsics = Intrinsics(
            width=int(camera["w"]),
            height=int(camera["h"]),
            fx=float(camera["fx"]),
            fy=float(camera["fy"]),
            cx=float(camera["cx"]),
            cy=float(camera["cy"]),
        )
        return intrinsics, float(camera["scale"])
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{path}: not valid JSON ({exc})") from exc
    except (KeyError, TypeError, ValueError) as exc:
        raise DatasetError(
            f'{path}: expected {{"camera": {{"w", "h", "fx", "fy", "cx", "cy", "scale"}}}} '
            f"with numbers, problem with {exc}"
        ) from exc


def open_replica(scene_dir: Path) -> ImageSequence:
    """Open one Replica scene folder (lazy frames; poses read now and converted to OpenGL)."""
    scene_dir = Path(scene_dir)
    results = require_dir(scene_dir / "results", "results/frame*.jpg and results/depth*.png")
    rgb_paths = listing(results, "frame*.jpg")
    depth_paths = listing(results, "depth*.png")
    traj = scene_dir / "traj.txt"
    rows = read_float_rows(traj, 16)
    check_counts(
        {
            f"{results}/frame*.jpg": len(rgb_paths),
            f"{results}/depth*.png": len(depth_paths),
            f"{traj} (lines)": len(rows),
        }
    )
    c2w_cv = np.array([values for _, values in rows], dtype=np.float64).reshape(-1, 4, 4)

    params = scene_dir.parent / "cam_params.json"
    if params.is_file():
        intrinsics, scale = read_cam_params(params)
        source = str(params)
    else:
        intrinsics, scale = PUBLISHED_INTRINSICS, DEPTH_SCALE["replica"]
        source = f"the published Replica camera (no {params})"
    size = (intrinsics.height, intrinsics.width)
    for path in (rgb_paths[0], depth_paths[0]):
        if image_size(path) != size:
            h, w = image_size(path)
            raise DatasetError(
                f"{path}: image is {w}x{h} (WxH) but the intrinsics from {source} are for "
                f"{intrinsics.width}x{intrinsics.height}; fix or write {params}"
            )

    mesh = scene_dir.parent / f"{scene_dir.name}_mesh.ply"
    return ImageSequence(
        name=scene_dir.name,
        format="replica",
        root=scene_dir,
        intrinsics=intrinsics,
        gt_poses=opencv_to_opengl(invalid_to_nan(c2w_cv)),
        bound=published_bound("replica", scene_dir.name),
        gt_mesh_path=mesh,
        paper_gt_mesh_path=mesh,  # Replica's numbers are scored against the raw mesh, uncut
        depth_scale=scale,
        extra={"marching_cubes_bound": published_bound("replica", scene_dir.name, "marching_cubes_bound")},
        rgb_paths=rgb_paths,
        depth_paths=depth_paths,
        rgb_size=size,
        depth_size=size,
    )
