"""Published scene bounds of the paper's sequences, shipped as data in bounds.json.

Readers use the 'benchmark' source: the CVPR 2024 benchmark's own configs where it has them (Replica, whose
boxes differ from Co-SLAM's and set the reference implementation's grid sizes, so its published numbers),
Co-SLAM's everywhere else (docs/protocol.md, "published scene bounds").
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

BOUNDS_FILE = Path(__file__).with_name("bounds.json")
KINDS = ("bound", "marching_cubes_bound")
SOURCES = ("benchmark", "coslam")


@lru_cache(maxsize=1)
def _table() -> dict:
    return json.loads(BOUNDS_FILE.read_text())


def canonical_scene_name(format: str, scene_name: str) -> str | None:
    """The bounds table's name for a scene folder or short name ('br', 'fr1/desk', 'scene0000'), or None."""
    entry = _table().get(format)
    if entry is None:
        return None
    if scene_name in entry["scenes"]:
        return scene_name
    return entry["aliases"].get(scene_name)


def published_bound(format: str, scene_name: str, kind: str = "bound", source: str = "benchmark") -> np.ndarray | None:
    """[3, 2] float64 box [[x_min, x_max], [y_min, y_max], [z_min, z_max]] in metres, or None if unpublished.

    `kind` is 'bound' (the box that normalises coordinates) or 'marching_cubes_bound' (mesh extraction);
    `source` 'benchmark' falls back to Co-SLAM's values where the benchmark has no config of its own.
    """
    if kind not in KINDS or source not in SOURCES:
        raise ValueError(f"kind must be one of {KINDS} and source one of {SOURCES}, got {kind!r}, {source!r}")
    name = canonical_scene_name(format, scene_name)
    if name is None:
        return None
    scene = _table()[format]["scenes"][name]
    values = scene.get(source, scene["coslam"])[kind]
    return np.array(values, dtype=np.float64)
