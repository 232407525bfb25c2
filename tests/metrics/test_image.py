import math

import numpy as np
import pytest
import torch

from engine.metrics.image import depth_l1_cm, psnr


def test_psnr_hand_computed():
    gt = np.zeros((2, 2, 3))
    pred = gt.copy()
    pred[0, 0] = 0.1  # one pixel of four off by 0.1 in every channel: MSE = 0.01 / 4
    assert psnr(pred, gt) == pytest.approx(-10 * math.log10(0.0025), abs=1e-12)  # 26.02 dB
    only_that_pixel = np.array([[True, False], [False, False]])
    assert psnr(pred, gt, mask=only_that_pixel) == pytest.approx(20.0, abs=1e-12)
    assert psnr(gt, gt) == math.inf


def test_psnr_accepts_torch_tensors():
    gt = torch.zeros(2, 2, 3)
    pred = gt.clone()
    pred[1, 1] = 0.1
    assert psnr(pred, gt) == pytest.approx(-10 * math.log10(0.0025), abs=1e-5)
    assert psnr(pred, gt.numpy(), mask=torch.tensor([[False, False], [False, True]])) == pytest.approx(20.0, abs=1e-5)


def test_depth_l1_uses_only_valid_ground_truth_and_the_mask():
    pred = np.array([1.0, 2.0, 3.0, 4.0])
    gt = np.array([1.1, 0.0, 2.7, np.nan])  # 0 and NaN are "no measurement"
    assert depth_l1_cm(pred, gt) == pytest.approx(100 * (0.1 + 0.3) / 2)
    assert depth_l1_cm(pred, gt, mask=np.array([True, True, False, True])) == pytest.approx(10.0)
    assert depth_l1_cm(torch.tensor(pred), torch.tensor(gt)) == pytest.approx(20.0)


def test_image_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="shape"):
        psnr(np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="mask shape"):
        psnr(np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), mask=np.ones((3, 2), dtype=bool))
    with pytest.raises(ValueError, match="selects no pixel"):
        psnr(np.zeros((2, 2, 3)), np.zeros((2, 2, 3)), mask=np.zeros((2, 2), dtype=bool))
    with pytest.raises(ValueError, match="no pixel has a valid ground-truth depth"):
        depth_l1_cm(np.ones(3), np.zeros(3))
