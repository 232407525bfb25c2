"""engine.data.bounds: the published scene boxes."""

from engine.data.bounds import published_bound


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
