"""What tracking and mapping share: the field F, the renderer G, the sampling and the one loss."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from engine.config import ImplicitExperiment
from engine.data.sequence import Frame
from engine.fields import Field, build_field
from engine.render import Renderer, build_renderer, render_rays
from engine.slam.losses import LossTerms, slam_loss


@dataclass
class FrameTensors:
    """One frame on the run's device, flattened to pixels (row-major: index = row * W + column)."""

    index: int
    directions: torch.Tensor  # [H*W, 3] camera-frame ray directions (OpenGL, |z| = 1)
    rgb: torch.Tensor  # [H*W, 3]
    depth: torch.Tensor  # [H*W] metres, 0 = none
    height: int
    width: int

    @classmethod
    def from_frame(cls, frame: Frame, directions: torch.Tensor, device: torch.device) -> FrameTensors:
        h, w = frame.depth.shape
        return cls(
            frame.index,
            directions,
            torch.as_tensor(frame.rgb, dtype=torch.float32, device=device).reshape(-1, 3),
            torch.as_tensor(frame.depth, dtype=torch.float32, device=device).reshape(-1),
            h,
            w,
        )

    def interior(self, edge_px: int) -> torch.Tensor:
        """Flat indices [M] of the pixels at least edge_px from every border (all pixels if none remain)."""
        rows = torch.arange(edge_px, self.height - edge_px, device=self.depth.device)
        cols = torch.arange(edge_px, self.width - edge_px, device=self.depth.device)
        if len(rows) == 0 or len(cols) == 0:
            return torch.arange(self.height * self.width, device=self.depth.device)
        return (rows[:, None] * self.width + cols[None, :]).reshape(-1)


def world_rays(c2w: torch.Tensor, directions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Origins and directions [R, 3] in the world of camera rays [R, 3] under c2w [4, 4] or [R, 4, 4]."""
    if c2w.dim() == 2:
        return c2w[:3, 3].expand(len(directions), 3), directions @ c2w[:3, :3].T
    return c2w[:, :3, 3], (c2w[:, :3, :3] @ directions[:, :, None]).squeeze(-1)


class SceneModel(nn.Module):
    """The map (F and G) plus the settings that turn rays into the SLAM loss (the implicit system only: the
    explicit one has its own mapper, engine/slam/explicit.py)."""

    bound: torch.Tensor  # buffer [3, 2] float32, metres

    def __init__(self, config: ImplicitExperiment, field: Field, renderer: Renderer, bound: torch.Tensor) -> None:
        super().__init__()
        self.config = config
        self.field = field
        self.renderer = renderer
        self.register_buffer("bound", bound)

    @classmethod
    def build(cls, config: ImplicitExperiment, bound: np.ndarray, device: torch.device) -> SceneModel:
        """F and G of the config, freshly initialised from torch's global generator, over bound [3, 2]."""
        field = build_field(config.field, bound)
        renderer = build_renderer(config.renderer)
        return cls(config, field, renderer, torch.as_tensor(bound, dtype=torch.float32)).to(device)

    def loss(
        self,
        c2w: torch.Tensor,
        directions: torch.Tensor,
        target_rgb: torch.Tensor,
        target_depth: torch.Tensor,
        progress: float,
        jitter_uniforms: torch.Tensor | None = None,
    ) -> LossTerms:
        """Render camera rays under c2w ([4, 4] or one per ray) and score them against their targets;
        `jitter_uniforms` [R, S] fix the sampling jitter (tracking reuses one draw per frame)."""
        origins, dirs = world_rays(c2w, directions)
        out = self.render(origins, dirs, target_depth, progress, jitter_uniforms)
        cfg = self.config
        return slam_loss(out.rgb, out.depth, out.sdf, out.z, target_rgb, target_depth, cfg.truncation_m, cfg.loss)

    def render(
        self,
        origins: torch.Tensor,
        dirs: torch.Tensor,
        depth: torch.Tensor,
        progress: float,
        jitter_uniforms: torch.Tensor | None = None,
    ):
        """RenderOutput of world rays; the sensor depth guides the samples (0 = sample to the bound)."""
        return render_rays(
            self.field,
            self.renderer,
            origins,
            dirs,
            depth,
            sampling=self.config.sampling,
            truncation=self.config.truncation_m,
            bound=self.bound,
            progress=progress,
            jitter_uniforms=jitter_uniforms,
        )

    def frozen(self) -> _Frozen:
        """Context manager: no map gradients (tracking optimises the pose only)."""
        return _Frozen(self)


class _Frozen:
    def __init__(self, model: nn.Module) -> None:
        self.model = model
        self.previous: list[tuple[nn.Parameter, bool]] = []

    def __enter__(self) -> None:
        self.previous = [(p, p.requires_grad) for p in self.model.parameters()]
        for p, _ in self.previous:
            p.requires_grad_(False)

    def __exit__(self, *exc) -> None:
        for p, flag in self.previous:
            p.requires_grad_(flag)
