"""Image metrics of rendered frames: PSNR (colour in [0, 1]) and Depth L1 (cm), with validity masks.

Both accept numpy arrays or torch tensors (any device) and return a Python float. They reduce over the
selected pixels as one pool (a pixel-weighted mean), so a batch of rays and a full image are treated alike.
"""

from __future__ import annotations

import math

import numpy as np


def psnr(pred, gt, mask=None) -> float:
    """Peak signal-to-noise ratio in dB of colours in [0, 1]: -10 log10(MSE over the masked pixels).

    pred, gt: [..., 3] (or any equal shapes); mask: bool over the leading dims (e.g. [H, W]) or the full
    shape. Identical images give inf. Raises ValueError when the mask selects no pixel.
    """
    pred, gt = _pair(pred, gt, "psnr")
    selected = _selection(mask, gt.shape, "psnr")
    squared = (pred - gt) ** 2
    if selected is not None:
        squared = squared[selected]
    if squared.size == 0:
        raise ValueError("psnr: the mask selects no pixel")
    mse = float(squared.mean())
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def depth_l1_cm(pred, gt, mask=None) -> float:
    """Mean |pred - gt| in cm over pixels with a finite ground-truth depth > 0 (and `mask`, if given).

    pred, gt: depth in metres of equal shape ([H, W] or [R]); mask: bool over the leading dims.
    Raises ValueError when no pixel is left.
    """
    pred, gt = _pair(pred, gt, "depth_l1_cm")
    valid = np.isfinite(gt) & (gt > 0)
    selected = _selection(mask, gt.shape, "depth_l1_cm")
    if selected is not None:
        valid &= selected
    if not valid.any():
        raise ValueError("depth_l1_cm: no pixel has a valid ground-truth depth (> 0) inside the mask")
    return 100.0 * float(np.abs(pred[valid] - gt[valid]).mean())


def _to_numpy(array) -> np.ndarray:
    if hasattr(array, "detach"):  # torch.Tensor, without importing torch here
        array = array.detach().cpu().numpy()
    return np.asarray(array, dtype=np.float64)


def _pair(pred, gt, name: str) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = _to_numpy(pred), _to_numpy(gt)
    if pred.shape != gt.shape:
        raise ValueError(f"{name}: prediction shape {pred.shape} differs from ground truth shape {gt.shape}")
    return pred, gt


def _selection(mask, shape: tuple[int, ...], name: str) -> np.ndarray | None:
    """A bool mask over the leading dims of `shape` (e.g. [H, W] for [H, W, 3]), expanded to `shape`.

    None means every pixel.
    """
    if mask is None:
        return None
    mask = _to_numpy(mask).astype(bool)
    if mask.shape != shape[: mask.ndim]:
        raise ValueError(f"{name}: mask shape {mask.shape} does not match the leading dims of {shape}")
    return np.broadcast_to(mask.reshape(mask.shape + (1,) * (len(shape) - mask.ndim)), shape)
