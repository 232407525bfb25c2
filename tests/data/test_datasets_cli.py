import numpy as np
import pytest
from tests.support.rgbd import SMALL_K, coded_depths, flat_colours, random_poses

from engine.cli import build_parser, main
from engine.data import DatasetError, detect_format, find_sequences, open_sequence
from engine.data.writers import write_replica, write_scannet


def two_replica_scenes(root):
    poses = random_poses(3)
    poses[2] = np.nan
    for scene in ("room0", "office9"):
        write_replica(root, scene, flat_colours(3, 12, 16), coded_depths(3, 12, 16, 6553.5), poses, SMALL_K)


def test_verify_a_dataset_root(tmp_path, capsys):
    two_replica_scenes(tmp_path / "Replica")
    assert main(["datasets", "verify", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [
        "office9: format replica, 3 frames, 2 valid poses, 16x12, fx 11.5 fy 12.25 cx 7.5 cy 5.75, "
        "bound none published",
        "room0: format replica, 3 frames, 2 valid poses, 16x12, fx 11.5 fy 12.25 cx 7.5 cy 5.75, "
        "bound [-2.9,8.9] [-3.2,5.5] [-3.5,3.3]",
    ]


def test_verify_reports_a_bad_sequence_and_exits_2(tmp_path, capsys):
    two_replica_scenes(tmp_path / "Replica")
    (tmp_path / "Replica" / "room0" / "results" / "frame000001.jpg").write_bytes(b"broken")
    assert main(["datasets", "verify", str(tmp_path / "Replica")]) == 0  # only the first and last frames read
    capsys.readouterr()
    assert main(["datasets", "verify", "--all-frames", str(tmp_path / "Replica")]) == 2
    captured = capsys.readouterr()
    assert captured.out.startswith("office9: format replica") and "room0" not in captured.out
    assert "frame000001.jpg: unreadable image" in captured.err and "1 of 2 sequences failed" in captured.err
    assert main(["datasets", "verify", str(tmp_path / "empty_or_missing")]) == 2
    assert "empty_or_missing: folder is missing" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["datasets", "verify", str(tmp_path / "empty")]) == 2
    assert "no sequence layout found" in capsys.readouterr().err


def test_detection_and_open_sequence_errors(tmp_path):
    two_replica_scenes(tmp_path / "Replica")
    scannet = write_scannet(
        tmp_path / "scans" / "scene0000_00",
        flat_colours(1, 12, 16),
        coded_depths(1, 12, 16, 1000.0),
        random_poses(1),
        SMALL_K,
    )
    assert detect_format(scannet) == "scannet" and detect_format(tmp_path / "Replica" / "room0") == "replica"
    assert find_sequences(tmp_path) == [tmp_path / "Replica" / "office9", tmp_path / "Replica" / "room0", scannet]
    with pytest.raises(DatasetError, match=r"Replica: not a known sequence layout"):
        open_sequence(tmp_path / "Replica")
    with pytest.raises(DatasetError, match=r"unknown dataset format 'kitti'"):
        open_sequence(scannet, format="kitti")
    with pytest.raises(DatasetError, match=r"bad option for the replica reader"):
        open_sequence(tmp_path / "Replica" / "room0", crop_edge=3)


def test_synth_wiring(tmp_path):
    out = tmp_path / "scene"
    assert (
        main(
            [
                "datasets",
                "synth",
                str(out),
                "--kind",
                "practical",
                "--frames",
                "2",
                "--size",
                "24x16",
                "--seed",
                "3",
                "--format",
                "neuralrgbd",
            ]
        )
        == 0
    )
    sequence = open_sequence(out)
    assert (sequence.format, len(sequence), sequence.intrinsics.width, sequence.intrinsics.height) == (
        "neuralrgbd",
        2,
        24,
        16,
    )
    assert sequence[1].clean_depth is not None
    assert main(["datasets", "synth", str(out), "--frames", "2", "--size", "24x16", "--format", "neuralrgbd"]) == 2


@pytest.mark.parametrize("size", ["320", "320x", "0x240", "axb"])
def test_synth_rejects_a_bad_size(size, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["datasets", "synth", "out", "--size", size])
    assert "--size" in capsys.readouterr().err
