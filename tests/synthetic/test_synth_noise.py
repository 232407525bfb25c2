"""The depth sensor model on hand-made depth images with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from engine.data.synthetic.noise import (
    FAR_RANGE,
    depth_sigma,
    edge_masks,
    hole_mask,
    noisy_colour,
    noisy_depth,
    quantise_disparity,
)


def test_sigma_grows_with_the_square_of_depth():
    # 1.2 mm + 1.9 mm * (z - 0.4)^2
    np.testing.assert_allclose(depth_sigma(np.array([0.4, 1.4, 2.4])), [0.0012, 0.0031, 0.0088])


def test_quantisation_rounds_the_disparity_to_an_eighth_of_a_pixel():
    # f b = 580 px * 0.075 m = 43.5 px m; at 2 m the disparity is 21.75 px = 174 / 8 exactly
    assert quantise_disparity(np.array([2.0]))[0] == pytest.approx(2.0)
    # 2.005 m: 8 * 43.5 / 2.005 = 173.57 -> 174 eighths -> back to 2.0 m; 2.01 m: 173.13 -> 173 -> 2.01156 m
    np.testing.assert_allclose(quantise_disparity(np.array([2.005, 2.01, 0.0])), [2.0, 348 / 173, 0.0])


def test_edges_split_into_far_and_near_side():
    depth = np.full((5, 6), 2.0)
    depth[:, :3] = 1.0  # a near surface on the left
    far, near = edge_masks(depth)
    assert far[:, 3].all() and far.sum() == 5  # the background column next to the edge
    assert near[:, 2].all() and near.sum() == 5


def test_far_side_of_edges_and_far_range_drop_out_while_a_thin_pole_survives():
    rng = np.random.default_rng(0)
    depth = np.full((40, 60), 2.0)
    depth[:, 30] = 1.0  # a one-pixel pole in front of a wall
    depth[:, 50:] = FAR_RANGE + 0.5
    noisy = noisy_depth(depth, rng)
    assert (noisy[:, 29] == 0).all() and (noisy[:, 31] == 0).all()  # the wall right beside the pole
    assert (noisy[:, 30] > 0).mean() > 0.9  # the pole itself (holes may take a few pixels)
    assert (noisy[:, 50:] == 0).all()
    assert (noisy == 0).mean() < 0.5


def test_noise_on_a_plane_has_the_modelled_spread():
    rng = np.random.default_rng(1)
    z = 2.5
    noisy = noisy_depth(np.full((200, 200), z), rng)
    measured = noisy[noisy > 0]
    step = z**2 / 348.0  # disparity step of 1/8 px at 2.5 m (17.96 mm)
    expected = np.sqrt(depth_sigma(z) ** 2 + step**2 / 12)  # Gaussian plus rounding variance
    assert measured.std() == pytest.approx(expected, rel=0.05)
    assert abs(measured.mean() - z) < 0.1 * expected
    assert len(np.unique(measured)) > 3  # several quantisation levels, not one


def test_holes_are_a_few_ellipses():
    rng = np.random.default_rng(2)
    masks = [hole_mask((48, 64), rng) for _ in range(50)]
    covered = np.mean([m.mean() for m in masks])
    assert 0.0 < covered < 0.1
    assert any(not m.any() for m in masks) and any(m.any() for m in masks)


def test_colour_noise_is_mild_and_clipped():
    rng = np.random.default_rng(3)
    rgb = np.full((50, 50, 3), 0.5, dtype=np.float32)
    rgb[0, 0] = 1.0
    noisy = noisy_colour(rgb, rng)
    assert noisy.min() >= 0 and noisy.max() <= 1
    assert (noisy - rgb)[1:].std() == pytest.approx(0.01, rel=0.1)
