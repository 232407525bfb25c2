"""Camera pose parametrisation for tracking and bundle adjustment.

A pose is a camera-to-world matrix [4, 4] (OpenGL convention, metres). The optimised parameters are a
quaternion q = (w, x, y, z), real part first, and the translation t of c2w, as in the reference implementation
(pytorch3d convention). The rotation formula scales by 2/|q|^2, so an unnormalised q still yields a
rotation; q is never renormalised after an optimiser step (the reference implementation does not either).
"""

from __future__ import annotations

import torch
from torch import nn


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] from quaternions [..., 4] (w, x, y, z); q need not be unit."""
    w, x, y, z = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    rows = (
        1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
        s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
        s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, -1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(rot: torch.Tensor) -> torch.Tensor:
    """Unit quaternions [..., 4] (w, x, y, z) with w >= 0 from rotation matrices [..., 3, 3].

    Shepperd's method: build the quaternion from the largest of the four diagonal combinations so no
    division by a value near zero happens, whatever the rotation.
    """
    m = rot
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    # 4*w^2, 4*x^2, 4*y^2, 4*z^2
    squares = torch.stack(
        [1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1
    ).clamp_min(0.0)
    # candidate i is the quaternion scaled by 4*q_i, computed from the off-diagonal terms
    w_row = torch.stack(
        [squares[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
    )
    x_row = torch.stack(
        [m[..., 2, 1] - m[..., 1, 2], squares[..., 1], m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1
    )
    y_row = torch.stack(
        [m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], squares[..., 2], m[..., 2, 1] + m[..., 1, 2]], -1
    )
    z_row = torch.stack(
        [m[..., 1, 0] - m[..., 0, 1], m[..., 2, 0] + m[..., 0, 2], m[..., 2, 1] + m[..., 1, 2], squares[..., 3]], -1
    )
    candidates = torch.stack([w_row, x_row, y_row, z_row], -2)  # [..., 4, 4]
    best = squares.argmax(-1)
    chosen = torch.gather(candidates, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = chosen / chosen.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def compose(rot: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
    """Homogeneous matrices [..., 4, 4] from rotations [..., 3, 3] and translations [..., 3]."""
    top = torch.cat([rot, trans[..., None]], -1)
    bottom = torch.zeros(top.shape[:-2] + (1, 4), dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([top, bottom], -2)


def constant_velocity(prev: torch.Tensor, prev2: torch.Tensor | None) -> torch.Tensor:
    """Predicted c2w of frame i from frames i-1 and i-2: (T[i-1] T[i-2]^-1) T[i-1]; T[i-1] without i-2."""
    if prev2 is None:
        return prev.clone()
    return prev @ torch.linalg.inv(prev2) @ prev


class PoseParameters(nn.Module):
    """A batch of optimisable poses: quaternions [N, 4] and translations [N, 3], one Adam group each."""

    def __init__(self, c2w: torch.Tensor) -> None:
        super().__init__()
        c2w = c2w.reshape(-1, 4, 4)
        self.quat = nn.Parameter(matrix_to_quaternion(c2w[:, :3, :3]).detach().clone())
        self.trans = nn.Parameter(c2w[:, :3, 3].detach().clone())

    def matrices(self) -> torch.Tensor:
        """Current c2w [N, 4, 4], differentiable in the parameters."""
        return compose(quaternion_to_matrix(self.quat), self.trans)

    def param_groups(self, lr_rot: float, lr_trans: float) -> list[dict]:
        """Adam parameter groups: rotation and translation with their own learning rates."""
        return [{"params": [self.quat], "lr": lr_rot}, {"params": [self.trans], "lr": lr_trans}]
