"""The contract between the SLAM driver (engine.slam.loop) and a SLAM system.

The driver owns what every run shares: frames and given poses, the scene box, seeding, cancellation,
divergence, progress, the held-out renders and the result. A system owns its map and what it does with
each frame: the unified loop of the paper's section 3 (engine.slam.implicit) tracks and maps; the explicit
hybrid encoding of section 4.2 (engine.slam.explicit) maps with given poses.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from engine.data.sequence import Frame
from engine.mesh import Mesh
from engine.results import Stage


@dataclass
class StepReport:
    """What one frame did, for the progress and the per-frame loss curve."""

    loss: float  # NaN where the frame ran no optimisation (mapping from given poses without a mapping call)
    stage: Stage


@dataclass
class SystemContext:
    """What the driver hands a system: the frames it will see (and their given poses), the box, the log."""

    frames: np.ndarray  # [N] frame indices, in order
    given_c2w: np.ndarray | None  # [N, 4, 4] given poses (mapping from external poses), None when tracking
    bound: np.ndarray  # [3, 2] metres
    log: list[str]


class SlamSystem(Protocol):
    tracking_ms: list[float]  # wall ms per tracked frame
    mapping_ms: list[float]  # wall ms per mapping call
    keyframe_positions: list[int]  # positions (into ctx.frames) of the keyframes, in order

    def first_frame(self, frame: Frame) -> StepReport:
        """Anchor the world and fit the map to the first frame."""
        ...

    def step(self, position: int, frame: Frame) -> StepReport:
        """Process frame `position` (> 0): its pose (tracked or given), mapping when due. Raises Diverged."""
        ...

    def estimates(self, done: int) -> np.ndarray:
        """[done, 4, 4] the current pose estimates of the processed frames (for the running ATE)."""
        ...

    def finish(self, done: int) -> tuple[np.ndarray, np.ndarray]:
        """(final, raw) trajectories [done, 4, 4] once the loop ends."""
        ...

    def render(self, c2w: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Colour [H, W, 3] and depth [H, W] rendered at c2w (the sensor depth may guide the samples)."""
        ...

    def mesh(self) -> Mesh | None:
        """The reconstruction, None where the map cannot give one."""
        ...

    def size_mb(self) -> float:
        """Parameters in MiB (the model-size column)."""
        ...

    def procedural(self) -> dict[str, float]:
        """The paper's procedural psnr (dB) and depth_l1_cm: means over the mapping iterations."""
        ...

    def curves(self) -> dict[str, list[float]]:
        """Per-iteration curves for curves.json (psnr, depth_l1_cm, ...)."""
        ...
