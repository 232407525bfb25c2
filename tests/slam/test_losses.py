import math
from types import SimpleNamespace

import pytest
import torch

from engine.slam.losses import slam_loss

PAPER_WEIGHTS = SimpleNamespace(rgb=5.0, depth=1.0, fs=10.0, center=50.0, tail=200.0, fs_target=1.0)
T = 0.1


def hand_made_batch():
    # ray 0: depth 1 m; samples: free space, centre (3 cm before d), tail (6 cm behind d), behind the band
    # ray 1: no depth; only its colour counts
    # ray 2: depth 2 m; one free-space sample, two centre samples, one behind
    z = torch.tensor([[0.5, 0.97, 1.06, 1.2], [0.5, 1.0, 1.5, 2.0], [1.0, 1.99, 2.0, 2.5]], dtype=torch.float64)
    sdf = torch.tensor([[0.8, 0.5, -0.5, -1.0], [5.0, 5.0, 5.0, 5.0], [0.9, 0.3, 0.1, -1.0]], dtype=torch.float64)
    rgb = torch.tensor([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [0.1, 0.2, 0.3]], dtype=torch.float64)
    target_rgb = torch.tensor([[0.6, 0.5, 0.5], [0.2, 0.0, 0.0], [0.1, 0.2, 0.3]], dtype=torch.float64)
    depth = torch.tensor([1.02, 3.0, 1.9], dtype=torch.float64)
    target_depth = torch.tensor([1.0, 0.0, 2.0], dtype=torch.float64)
    return rgb, depth, sdf, z, target_rgb, target_depth


def test_every_term_on_hand_computed_samples():
    terms = slam_loss(*hand_made_batch(), truncation=T, weights=PAPER_WEIGHTS)
    assert terms.rgb.item() == pytest.approx((0.01 + 0.04) / 9)  # mean over rays x channels, no-depth ray included
    assert terms.depth.item() == pytest.approx((0.02**2 + 0.1**2) / 2)  # the ray without depth is excluded
    assert terms.fs.item() == pytest.approx((0.2**2 + 0.1**2) / 2)
    # z + s T - d: ray 0 centre 0.97 + 0.05 - 1; ray 2 centres 1.99 + 0.03 - 2 and 2.0 + 0.01 - 2
    # a global mean over the 3 centre samples, not a per-ray mean first
    assert terms.center.item() == pytest.approx((0.02**2 + 0.02**2 + 0.01**2) / 3)
    assert terms.tail.item() == pytest.approx((1.06 - 0.05 - 1.0) ** 2)
    assert terms.depth_l1.item() == pytest.approx((0.02 + 0.1) / 2)
    expected = 5 * terms.rgb + terms.depth + 10 * terms.fs + 50 * terms.center + 200 * terms.tail
    assert terms.total.item() == pytest.approx(expected.item())
    assert terms.psnr == pytest.approx(-10 * math.log10((0.01 + 0.04) / 9))


def test_gradients_reach_the_sdf_only_through_its_masks():
    rgb, depth, sdf, z, target_rgb, target_depth = hand_made_batch()
    sdf.requires_grad_(True)
    slam_loss(rgb, depth, sdf, z, target_rgb, target_depth, truncation=T, weights=PAPER_WEIGHTS).total.backward()
    # behind-the-band samples and every sample of the ray without depth get no SDF supervision
    assert sdf.grad[0, 3] == 0 and sdf.grad[2, 3] == 0 and torch.all(sdf.grad[1] == 0)
    # d/ds of 10 * mean((s-1)^2) over 2 front samples at s = 0.8: 10 * 2 * (-0.2) / 2
    assert sdf.grad[0, 0].item() == pytest.approx(-2.0)


def test_empty_masks_contribute_zero_not_nan():
    rgb = torch.zeros(2, 3)
    terms = slam_loss(
        rgb,
        torch.zeros(2),
        torch.zeros(2, 3),
        torch.ones(2, 3),
        rgb,
        torch.zeros(2),
        truncation=T,
        weights=PAPER_WEIGHTS,
    )
    assert terms.total.item() == 0.0
    assert terms.depth.item() == 0.0 and terms.fs.item() == 0.0 and terms.center.item() == 0.0


def test_the_loss_variant_moves_the_free_space_target():
    """The strategy study's loss variant (loss.fs_target 0.1): free space is pulled to s = 0.1 instead of 1."""
    variant = SimpleNamespace(**{**vars(PAPER_WEIGHTS), "fs_target": 0.1})
    terms = slam_loss(*hand_made_batch(), truncation=T, weights=variant)
    # the two front samples (s = 0.8 on ray 0, s = 0.9 on ray 2) against 0.1
    assert terms.fs.item() == pytest.approx((0.7**2 + 0.8**2) / 2)
    original = slam_loss(*hand_made_batch(), truncation=T, weights=PAPER_WEIGHTS)
    assert terms.center.item() == original.center.item() and terms.rgb.item() == original.rgb.item()
