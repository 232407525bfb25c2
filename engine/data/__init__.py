"""RGB-D sequences: one reader per on-disk format, all producing `Sequence` in the internal OpenGL convention."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from pathlib import Path

from engine.errors import DatasetError
from engine.data.sequence import Frame, Intrinsics, Sequence

__all__ = [
    "DatasetError",
    "Frame",
    "Intrinsics",
    "Sequence",
    "FORMATS",
    "detect_format",
    "find_sequences",
    "open_sequence",
]

FORMATS = ("replica", "neuralrgbd", "scannet", "tum")


def detect_format(path: Path) -> str | None:
    """The format whose layout the folder `path` has, or None (see each reader's module docstring)."""
    path = Path(path)
    if (path / "results").is_dir() and (path / "traj.txt").is_file():
        return "replica"
    if (path / "images").is_dir() and (path / "poses.txt").is_file():
        return "neuralrgbd"
    if any((base / "color").is_dir() and (base / "pose").is_dir() for base in (path, path / "frames")):
        return "scannet"
    if (path / "rgb.txt").is_file() and (path / "depth.txt").is_file():
        return "tum"
    return None


def open_sequence(path: Path, format: str | None = None, **options) -> Sequence:
    """Open the sequence in folder `path`, detecting its format from the layout unless `format` is given.

    `options` go to the format's reader (ScanNet: crop_edge; TUM: intrinsics, distortion, max_dt,
    frame_rate, crop_size, crop_edge).
    """
    from engine.data.neuralrgbd import open_neuralrgbd
    from engine.data.replica import open_replica
    from engine.data.scannet import open_scannet
    from engine.data.tum import open_tum

    readers: dict[str, Callable[..., Sequence]] = {
        "replica": open_replica,
        "neuralrgbd": open_neuralrgbd,
        "scannet": open_scannet,
        "tum": open_tum,
    }
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: folder is missing (expected an RGB-D sequence folder)")
    if format is None:
        format = detect_format(path)
        if format is None:
            raise DatasetError(
                f"{path}: not a known sequence layout; expected one of: Replica (results/ + traj.txt), "
                "NeuralRGBD (images/ + poses.txt), ScanNet (color/ + depth/ + pose/), TUM (rgb.txt + depth.txt)"
            )
    if format not in readers:
        raise DatasetError(f"unknown dataset format {format!r}; choose one of {', '.join(FORMATS)}")
    reader = readers[format]
    try:
        inspect.signature(reader).bind(path, **options)
    except TypeError as exc:
        raise DatasetError(f"bad option for the {format} reader: {exc}") from exc
    return reader(path, **options)


def find_sequences(root: Path, max_depth: int = 3) -> list[Path]:
    """Sequence folders at or below `root` (the root itself, or e.g. Replica/<scene>, scans/<scene>), sorted."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: folder is missing")
    if detect_format(root) is not None:
        return [root]
    if max_depth == 0:
        return []
    found = []
    for child in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        found.extend(find_sequences(child, max_depth - 1))
    return found
