"""Camera tracking against the frozen map (paper section 3.2; docs/protocol.md, "tracking").

Per frame: a fresh Adam over (quaternion, translation), a fixed set of pixels away from the image edge,
the full SLAM loss, and the pose with the lowest loss among those evaluated is kept. Each pose is scored
before its step, so the prediction itself is a candidate and the pose after the last step is not (as in
the reference implementation). With `fixed_jitter` the samples along each ray are also the same in every
step: the reference implementation redraws their jitter, which adds sampling noise to the loss, so its
best-loss pick partly chooses noise (measured in docs/benchmarks.md, "Studies behind the
defaults").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from engine.config import TrackingConfig
from engine.slam.keyframes import sample_without_replacement
from engine.slam.pose import PoseParameters
from engine.slam.scene import FrameTensors, SceneModel


class Diverged(RuntimeError):
    """The optimisation produced a non-finite or exploding loss; the run stops with status 'diverged'."""


@dataclass
class TrackResult:
    c2w: torch.Tensor  # [4, 4] the best evaluated pose
    loss: float  # its loss
    initial_loss: float  # the loss of the prediction


def check_loss(value: float, max_loss: float, where: str) -> None:
    """Raise Diverged for a NaN / inf loss or one above max_loss."""
    if not math.isfinite(value) or value > max_loss:
        raise Diverged(f"{where}: loss {value:.4g} (limit divergence.max_loss = {max_loss:g})")


def track_frame(
    scene: SceneModel,
    frame: FrameTensors,
    prediction: torch.Tensor,
    cfg: TrackingConfig,
    generator: torch.Generator,
    progress: float,
    max_loss: float,
) -> TrackResult:
    """Optimise the pose of `frame` starting from `prediction` [4, 4]; the map is not changed."""
    interior = frame.interior(cfg.edge_px)
    chosen = interior[
        sample_without_replacement(len(interior), min(cfg.pixels, len(interior)), generator).to(interior.device)
    ]
    directions, rgb, depth = frame.directions[chosen], frame.rgb[chosen], frame.depth[chosen]
    jitter = None
    if cfg.fixed_jitter:
        jitter = torch.rand(len(chosen), scene.config.sampling.samples_per_ray, generator=generator).to(depth.device)
    pose = PoseParameters(prediction)
    optimizer = torch.optim.Adam(pose.param_groups(cfg.lr_rot, cfg.lr_trans))
    best_c2w, best_loss, initial_loss = prediction, math.inf, math.nan
    with scene.frozen():
        for step in range(cfg.iters):
            c2w = pose.matrices()[0]
            loss = scene.loss(c2w, directions, rgb, depth, progress, jitter).total
            value = loss.item()
            check_loss(value, max_loss, f"tracking frame {frame.index}, step {step}")
            if step == 0:
                initial_loss = value
            if value < best_loss:
                best_c2w, best_loss = c2w.detach().clone(), value
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
    return TrackResult(best_c2w, best_loss, initial_loss)
