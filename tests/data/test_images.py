"""engine.data.images: resizing, undistortion, remapping and depth quantisation against hand-computed cases."""

import numpy as np

from engine.data.images import Remap, depth_to_uint16, resize_bilinear, resize_nearest, undistortion_map


def test_bilinear_halving_averages_two_by_two_blocks():
    image = np.arange(4 * 6, dtype=np.float32).reshape(4, 6)
    blocks = image.reshape(2, 2, 3, 2).mean(axis=(1, 3))  # pixel-centre mapping, as cv2.resize INTER_LINEAR
    np.testing.assert_allclose(resize_bilinear(image, 2, 3), blocks)
    assert resize_bilinear(np.zeros((4, 6, 3)), 2, 3).shape == (2, 3, 3)


def test_bilinear_align_corners_keeps_the_corners():
    row = np.array([[0.0, 10.0, 20.0]])
    np.testing.assert_allclose(resize_bilinear(row, 1, 5, align_corners=True), [[0, 5, 10, 15, 20]])
    # pixel-centre mapping instead clamps at the borders: dst x -> (x + 0.5) * 3/5 - 0.5
    np.testing.assert_allclose(resize_bilinear(row, 1, 5), [[0, 4, 10, 16, 20]])


def test_nearest_uses_floor_of_scaled_index():
    image = np.arange(10).reshape(1, 10)
    assert resize_nearest(image, 1, 4).tolist() == [[0, 2, 5, 7]]  # floor(i * 2.5)


def test_undistortion_map_at_a_hand_computed_pixel():
    k = np.array([[100.0, 0, 8], [0, 100.0, 6], [0, 0, 1]])
    source = undistortion_map(k, np.array([0.1, 0.5, 0.01, 0.02, 2.0]), 12, 24)
    # pixel (row 6, col 18): x = 0.1, y = 0, r^2 = 0.01, radial = 1 + 0.1e-2 + 0.5e-4 + 2e-6 = 1.001052;
    # x_d = 0.1001052 + p2 (r^2 + 2x^2) = 0.1001052 + 0.0006, y_d = p1 (r^2 + 2y^2) = 0.0001
    np.testing.assert_allclose(source[:, 6, 18], [6.01, 18.07052], atol=1e-12)
    np.testing.assert_allclose(undistortion_map(k, np.zeros(5), 12, 24)[:, 3, 5], [3, 5])


def test_remap_is_exact_on_a_linear_image_and_black_outside():
    rows, cols = np.mgrid[0:12, 0:16].astype(np.float32)
    image = np.stack([rows, cols], axis=-1)
    source = np.array([[[2.25, -3.0]], [[7.5, 4.0]]])  # two output pixels: inside, outside
    out = Remap(source, 12, 16).apply(image)
    np.testing.assert_allclose(out[0, 0], [2.25, 7.5], atol=1e-6)
    np.testing.assert_array_equal(out[0, 1], [0, 0])
    # half a pixel beyond the last column: only the inside neighbour contributes (constant-0 border)
    np.testing.assert_allclose(Remap(np.array([[[0.0]], [[15.5]]]), 12, 16).apply(image)[0, 0], [0, 7.5])


def test_depth_quantisation_rounds_clips_and_marks_invalid():
    depth = np.array([[0.0, 1.00009, 1.00011, 20.0], [np.nan, np.inf, -1.0, 2.5]])
    assert depth_to_uint16(depth, 5000.0).tolist() == [[0, 5000, 5001, 65535], [0, 0, 0, 12500]]
