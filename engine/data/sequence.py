"""The one in-memory shape of an RGB-D sequence that every reader produces.

Internal camera convention (for every format, converted at load): camera-to-world matrices `c2w` in the
OpenGL convention (camera looks along -z, y up, x right), world units metres. The camera-frame ray of the
integer pixel (u = column, v = row) is ((u - cx)/fx, -(v - cy)/fy, -1), so a sample at parameter z lies at
z-depth z. Readers of OpenCV-convention poses (Replica, ScanNet, TUM) negate columns 1 and 2 of c2w.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterator

import numpy as np

# c2w (OpenCV) @ CV_TO_GL = c2w (OpenGL), and the same matrix converts back.
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


def opencv_to_opengl(c2w: np.ndarray) -> np.ndarray:
    """Convert camera-to-world matrices [...,4,4] between the OpenCV and OpenGL camera conventions."""
    return c2w @ CV_TO_GL


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def camera_directions(self) -> np.ndarray:
        """[H, W, 3] OpenGL camera-frame ray directions with |z| = 1 (integer pixels, no +0.5)."""
        v, u = np.meshgrid(np.arange(self.height), np.arange(self.width), indexing="ij")
        return np.stack(
            [(u - self.cx) / self.fx, -(v - self.cy) / self.fy, -np.ones_like(u, dtype=np.float64)], axis=-1
        ).astype(np.float32)


@dataclass
class Frame:
    index: int
    rgb: np.ndarray  # [H, W, 3] float32 in [0, 1]
    depth: np.ndarray  # [H, W] float32 metres; 0 = no measurement (the input depth the system sees)
    c2w: np.ndarray | None  # [4, 4] float64 ground-truth pose, OpenGL; None where the ground truth is invalid
    clean_depth: np.ndarray | None = None  # noise-free depth where the dataset has it (NeuralRGBD depth/)
    timestamp: float | None = None


@dataclass
class Sequence(ABC):
    """A sequence of posed RGB-D frames. Frames are read lazily; poses are read at open time.

    `gt_poses` is [N, 4, 4] float64 with NaN wherever the ground truth is missing or not finite;
    `valid` marks frames whose ground truth is usable. Such frames are never given an identity pose.
    """

    name: str
    format: str
    root: Path
    intrinsics: Intrinsics
    gt_poses: np.ndarray
    bound: np.ndarray | None = None  # [3, 2] published scene bound (metres, world frame) where known
    gt_mesh_path: Path | None = None  # where the format keeps the GT mesh (may not exist); None: no such place
    # the ground truth the paper's numbers were scored against, as the dataset releases it for evaluation
    # (docs/protocol.md, evaluation protocols); None: the format has none
    paper_gt_mesh_path: Path | None = None
    timestamps: np.ndarray | None = None
    depth_scale: float = 1.0
    extra: dict = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.gt_poses).all(axis=(1, 2))

    def __len__(self) -> int:
        return len(self.gt_poses)

    @abstractmethod
    def frame(self, i: int) -> Frame:
        """Read frame i (0-based position in the sequence)."""

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(f"frame {i} out of range for a sequence of {len(self)} frames")
        return self.frame(i % len(self))

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self)):
            yield self.frame(i)

    def pose_or_none(self, i: int) -> np.ndarray | None:
        pose = self.gt_poses[i]
        return pose.copy() if np.isfinite(pose).all() else None
