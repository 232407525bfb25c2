"""The one SLAM objective shared by initialisation, tracking and mapping (the supplementary's total loss).

L = w_rgb L_rgb + w_depth L_depth + w_fs L_fs + w_center L_center + w_tail L_tail, where
- L_rgb: mean over all rays and channels of the squared colour error (rays without depth included);
- L_depth: mean over rays with depth d > 0 of the squared depth error;
- L_fs: mean over free-space samples (z < d - T) of (s - 1)^2, s the SDF in truncation units (the target 1
  is `loss.fs_target`, which the strategy study's loss variant changes; docs/protocol.md);
- L_center / L_tail: mean over samples within 0.4 T of d (centre) or between 0.4 T and T (tail) of
  (z + s T - d)^2, in metres^2.
Every mean is a global mean over the masked entries of the batch (the reference implementation's
normalisation, not the paper's per-ray means; docs/protocol.md, "loss"). An empty mask contributes 0
instead of the reference implementation's NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from engine.fields.explicit import ExplicitLossWeights

# fraction of T around the surface that counts as "centre" (hard-coded in the reference implementation)
CENTER_BAND = 0.4


@dataclass
class LossTerms:
    total: torch.Tensor  # scalar, differentiable
    rgb: torch.Tensor
    depth: torch.Tensor
    fs: torch.Tensor
    center: torch.Tensor
    tail: torch.Tensor
    depth_l1: torch.Tensor  # metres, mean |rendered - sensor depth| over rays with depth (not weighted)

    @property
    def psnr(self) -> float:
        """PSNR (dB) of the batch colour, from the colour MSE (the paper's procedural metric)."""
        mse = self.rgb.detach().item()
        return math.inf if mse <= 0 else -10.0 * math.log10(mse)


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    count = mask.sum()
    return (values * mask).sum() / count.clamp_min(1)


def slam_loss(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    sdf: torch.Tensor,
    z: torch.Tensor,
    target_rgb: torch.Tensor,
    target_depth: torch.Tensor,
    truncation: float,
    weights,
) -> LossTerms:
    """The weighted loss of rendered rays against their targets.

    rgb [R, 3] and depth [R] are the rendered values; sdf and z [R, S] the raw SDF (truncation units) and
    z-depth of every sample; target_rgb [R, 3], target_depth [R] (0 = no depth); weights has the fields
    rgb, depth, fs, center, tail and fs_target (engine.config.LossWeights).
    """
    has_depth = target_depth > 0
    d = target_depth[:, None]
    valid = has_depth[:, None]
    front = valid & (z < d - truncation)
    near = valid & ((z - d).abs() <= truncation)
    center = valid & ((z - d).abs() < CENTER_BAND * truncation)
    tail = near & ~center

    loss_rgb = ((rgb - target_rgb) ** 2).mean()
    loss_depth = _masked_mean((depth - target_depth) ** 2, has_depth)
    loss_fs = _masked_mean((sdf - weights.fs_target) ** 2, front)
    sdf_error = (z + sdf * truncation - d) ** 2
    loss_center = _masked_mean(sdf_error, center)
    loss_tail = _masked_mean(sdf_error, tail)
    total = (
        weights.rgb * loss_rgb
        + weights.depth * loss_depth
        + weights.fs * loss_fs
        + weights.center * loss_center
        + weights.tail * loss_tail
    )
    with torch.no_grad():
        depth_l1 = _masked_mean((depth - target_depth).abs(), has_depth)
    return LossTerms(total, loss_rgb, loss_depth, loss_fs, loss_center, loss_tail, depth_l1)


@dataclass
class ExplicitLoss:
    total: torch.Tensor  # scalar, differentiable
    rgb_l1: torch.Tensor
    depth_l1: torch.Tensor  # metres
    fs: torch.Tensor
    sdf: torch.Tensor
    rgb_mse: torch.Tensor  # for the procedural PSNR (not optimised)


def explicit_loss(
    rgb: torch.Tensor,
    depth: torch.Tensor,
    sdf: torch.Tensor,
    z: torch.Tensor,
    valid: torch.Tensor,
    target_rgb: torch.Tensor,
    target_depth: torch.Tensor,
    truncation: float,
    weights: ExplicitLossWeights,
) -> ExplicitLoss:
    """The H2-Mapping criterion of the explicit system over rays with valid depth.

    L = w_rgb mean|c^ - c| + w_d mean|d^ - d| + w_fs (1 - n_fs/n) mean((s - 1)^2 [z < d - T])
        + w_sdf (1 - n_sdf/n) mean((z + s T - d)^2 [|z - d| <= T]),
    the sample means taken over the real (non-padding) samples. The (1 - n_x/n) factors balance the two
    SDF terms by how few samples each has. Protocol choice: the reference implementation divides by
    every padded slot, which makes the weights depend on the longest ray in the batch.
    """
    d = target_depth[:, None]
    free = valid & (z < d - truncation)
    near = valid & ((z - d).abs() <= truncation)
    n_free, n_near = free.sum(), near.sum()
    n = (n_free + n_near).clamp_min(1)
    slots = valid.sum().clamp_min(1)
    fs = torch.where(free, (sdf - 1.0) ** 2, torch.zeros_like(sdf)).sum() / slots
    sdf_term = torch.where(near, (z + sdf * truncation - d) ** 2, torch.zeros_like(sdf)).sum() / slots
    rgb_l1 = (rgb - target_rgb).abs().mean()
    depth_l1 = (depth - target_depth).abs().mean()
    total = (
        weights.rgb * rgb_l1
        + weights.depth * depth_l1
        + weights.fs * (1 - n_free / n) * fs
        + weights.sdf * (1 - n_near / n) * sdf_term
    )
    with torch.no_grad():
        rgb_mse = ((rgb - target_rgb) ** 2).mean()
    return ExplicitLoss(total, rgb_l1, depth_l1.detach(), fs, sdf_term, rgb_mse)
