from pathlib import Path

import numpy as np

from engine.data.bounds import published_bound
from engine.data.io import Remap, depth_to_uint16, natural_key, resize_bilinear, resize_nearest, undistortion_map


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


def test_natural_sort():
    names = [Path(f"img{i}.png") for i in (10, 2, 1, 0, 11)]
    assert [p.name for p in sorted(names, key=natural_key)] == [
        "img0.png",
        "img1.png",
        "img2.png",
        "img10.png",
        "img11.png",
    ]


def test_published_bounds_table():
    assert published_bound("replica", "room1", source="coslam").tolist() == [[-5.6, 1.4], [-3.2, 2.8], [-1.6, 1.8]]
    assert published_bound("replica", "office0", "marching_cubes_bound", source="coslam").tolist() == [
        [-2.2, 2.6],
        [-3.4, 2.1],
        [-1.4, 2.0],
    ]
    assert published_bound("replica", "office3").tolist() == [[-5.7, 4.1], [-6.5, 3.9], [-1.8, 2.5]]
    # the benchmark has no configs of its own beyond Replica: Co-SLAM's values, reachable by short names
    assert published_bound("neuralrgbd", "gwr").tolist() == published_bound("neuralrgbd", "grey_white_room").tolist()
    assert published_bound("scannet", "0169").tolist() == [[0.5, 9.1], [-0.3, 7.8], [-0.3, 2.7]]
    assert published_bound("tum", "fr2/xyz").tolist() == [[-0.5, 8.0], [-3.5, 3.0], [-0.3, 3.0]]
    assert published_bound("replica", "room9") is None and published_bound("azure", "x") is None
    scenes = {
        fmt: [s for s in names if published_bound(fmt, s) is not None]
        for fmt, names in {
            "replica": ["room0", "room1", "room2", "office0", "office1", "office2", "office3", "office4"],
            "neuralrgbd": ["br", "ck", "gr", "gwr", "ma", "tg", "wr"],
            "scannet": ["scene0000", "scene0059", "scene0106", "scene0169", "scene0181", "scene0207"],
            "tum": ["fr1/desk", "fr2/xyz", "fr3/office"],
        }.items()
    }
    assert [len(v) for v in scenes.values()] == [8, 7, 6, 3]
    for fmt, names in scenes.items():
        for name in names:
            box = published_bound(fmt, name)
            assert box.shape == (3, 2) and (box[:, 1] > box[:, 0]).all()
