"""`nerfslam eval`'s evo-like options, each checked against evo itself: `--align se3|sim3|none`,
`--align-origin`, `--plot DIR`, `--save-results FILE` and `nerfslam eval table FILE...` (evo_res's job); and the
protocol it picks for a generated scene and for recorded data (printed, with why)."""

from __future__ import annotations

import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core import sync
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from engine.cli import main
from engine.data.sequence import Intrinsics
from engine.data.synthetic.generate import SYNTHETIC_MARKER
from engine.data.writers import write_replica
from engine.metrics.trajectory import write_tum_trajectory

INTRINSICS = Intrinsics(width=32, height=24, fx=20.0, fy=20.0, cx=15.5, cy=11.5)
N = 30


def walk(n: int, seed: int) -> np.ndarray:
    """OpenGL c2w of a camera wandering through a room: random turns, a random walk of 10 cm steps."""
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.from_rotvec(rng.normal(scale=0.4, size=(n, 3))).as_matrix()
    poses[:, :3, 3] = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)
    return poses


@pytest.fixture
def scene(tmp_path: Path) -> tuple[Path, np.ndarray]:
    poses = walk(N, seed=3)
    black = [np.zeros((24, 32, 3), np.float32)] * N
    path = write_replica(tmp_path / "Replica", "walk", black, [np.ones((24, 32), np.float32)] * N, poses, INTRINSICS)
    return path, poses


def scaled_estimate(tmp_path: Path, poses: np.ndarray, scale: float) -> Path:
    """The ground truth moved rigidly, scaled by `scale` (a monocular system's unknown scale) and noised."""
    moved = np.eye(4)
    moved[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    moved[:3, 3] = [1.0, -0.5, 0.2]
    estimate = moved @ poses
    estimate[:, :3, 3] *= scale
    estimate[:, :3, 3] += np.random.default_rng(7).normal(scale=0.02, size=(N, 3))
    path = tmp_path / f"est_x{scale}.txt"
    write_tum_trajectory(path, estimate, np.arange(N, dtype=np.float64))
    return path


def evo_ape(reference: Path, estimate: Path, align: bool, correct_scale: bool, align_origin: bool) -> dict:
    """evo_ape's statistics of the translation part, the files read as evo reads them (evo_ape tum REF EST ...)."""
    traj_ref = file_interface.read_tum_trajectory_file(str(reference))
    traj_est = file_interface.read_tum_trajectory_file(str(estimate))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est)
    if align or correct_scale:
        traj_est.align(traj_ref, correct_scale=correct_scale)
    elif align_origin:
        traj_est.align_origin(traj_ref)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((traj_ref, traj_est))
    return ape.get_all_statistics()


def eval_cli(capsys, scene: Path, estimate: Path, *flags: str) -> tuple[int, str]:
    code = main(["eval", "--dataset", str(scene), "--trajectory", str(estimate), *flags])
    out = capsys.readouterr()
    return code, out.out + out.err


@pytest.mark.parametrize(
    "flags, evo_flags",
    [
        (["--align", "sim3"], (True, True, False)),  # evo_ape -as
        (["--align", "se3"], (True, False, False)),  # evo_ape -a
        (["--align", "none"], (False, False, False)),  # evo_ape
        (["--align-origin"], (False, False, True)),  # evo_ape --align_origin
    ],
)
def test_each_alignment_equals_evo_ape_on_a_scaled_trajectory(tmp_path, capsys, scene, flags, evo_flags):
    path, poses = scene
    estimate = scaled_estimate(tmp_path, poses, scale=0.6)
    reference = tmp_path / "gt.txt"
    write_tum_trajectory(reference, poses, np.arange(N, dtype=np.float64))
    saved = tmp_path / "results.json"
    code, printed = eval_cli(capsys, path, estimate, *flags, "--save-results", str(saved))
    assert code == 0, printed
    ours = json.loads(saved.read_text())
    stats = evo_ape(reference, estimate, *evo_flags)
    for key, evo_key in (
        ("ate_cm", "rmse"),
        ("ate_mean_cm", "mean"),
        ("ate_median_cm", "median"),
        ("ate_max_cm", "max"),
        ("ate_std_cm", "std"),
    ):
        assert ours["metrics"][key] == pytest.approx(100 * stats[evo_key], abs=1e-6), key
    assert ours["options"]["align"] == ("none" if flags == ["--align-origin"] else flags[1])
    if flags == ["--align", "sim3"]:
        assert ours["metrics"]["ate_cm"] < 5.0  # the scale is found: only the 2 cm noise is left
    if flags == ["--align", "se3"]:
        assert ours["metrics"]["ate_cm"] > 10.0  # a rigid fit cannot undo a scale of 0.6 (13 cm here)


def test_results_files_tabulate_and_plots_are_written(tmp_path, capsys, scene):
    path, poses = scene
    estimate = scaled_estimate(tmp_path, poses, scale=0.6)
    files = []
    for align in ("se3", "sim3"):
        files.append(tmp_path / f"{align}.json")
        code, printed = eval_cli(
            capsys, path, estimate, "--align", align, "--save-results", str(files[-1]), "--plot", str(tmp_path / align)
        )
        assert code == 0, printed
        assert f"ATE aligned by {align}" in printed
        for name in ("trajectory.svg", "ate_error.svg"):
            svg = ET.parse(tmp_path / align / name).getroot()  # well-formed SVG
            assert svg.tag.endswith("svg") and svg.find("{http://www.w3.org/2000/svg}polyline") is not None
    code = main(["eval", "table", *map(str, files)])
    lines = capsys.readouterr().out.splitlines()
    assert code == 0 and len(lines) == 4  # header, rule, one row per file
    assert lines[0].split()[:4] == ["results", "sequence", "align", "protocol"]
    for line, file in zip(lines[2:], files):
        doc = json.loads(file.read_text())
        assert line.startswith(str(file)) and f" {doc['options']['align']} " in line
        assert f"{doc['metrics']['ate_cm']:.2f}" in line.split()  # ATE at the catalog's precision
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert main(["eval", "table", str(bad)]) == 2
    assert "not a results file of `nerfslam eval --save-results`" in capsys.readouterr().err


def test_the_protocol_follows_the_scenes_kind_and_says_why(tmp_path, capsys, scene):
    import trimesh

    path, poses = scene
    mesh = tmp_path / "room.ply"
    trimesh.creation.box(extents=(4.0, 3.0, 2.5)).subdivide_to_size(0.3).export(mesh)
    trajectory = tmp_path / "gt.txt"
    write_tum_trajectory(trajectory, poses, np.arange(N, dtype=np.float64))
    flags = ["--mesh", str(mesh), "--gt-mesh", str(mesh), "--samples", "2000"]
    code, printed = eval_cli(capsys, path, trajectory, *flags)
    assert code == 0 and "scored with the paper protocol: recorded data" in printed
    (path / SYNTHETIC_MARKER).write_text("{}")  # what the generator leaves in a scene it made
    code, printed = eval_cli(capsys, path, trajectory, *flags)
    assert code == 0 and "scored with the symmetric protocol: a generated scene" in printed
    code, printed = eval_cli(capsys, path, trajectory, *flags, "--protocol", "paper")
    assert code == 0 and "scored with the paper protocol: as asked with --protocol" in printed
    code, printed = eval_cli(capsys, path, trajectory, "--align", "se3", "--align-origin")
    assert code == 2 and re.search(r"--align-origin replaces the --align se3 fit", printed)
