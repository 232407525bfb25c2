"""The pages' pure helpers on hand-computed cases: trajectory plot data from the stored artifact, compare
verdicts, config diffs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from engine.metrics.trajectory import write_tum_trajectory
from server.routers.pages.common import format_metric
from server.routers.pages.compare import compare_cells, config_differences
from server.routers.pages.runs import estimate_plot, top_view_axes, trajectory_plot
from tests.support.web_scene import GT_FRAMES, circle_poses, estimated_poses


def _stored(estimate: np.ndarray, ground_truth: np.ndarray | None, error_cm, frames) -> dict:
    """A trajectory_plot.json in the engine's format (engine.pipeline)."""
    rows = lambda xyz: [[None if not math.isfinite(v) else float(v) for v in p] for p in xyz]  # noqa: E731
    return {
        "aligned": ground_truth is not None,
        "frames": [float(f) for f in frames],
        "estimate_aligned": rows(estimate),
        "ground_truth": None if ground_truth is None else rows(ground_truth),
        "error_cm": error_cm,
        "ate_cm": None if error_cm is None else 1.0,
    }


def test_top_view_drops_the_axis_the_camera_moves_least_along():
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 2.0], [2.0, 0.0, 4.0], [3.0, 0.1, 1.0]])  # y barely changes
    assert top_view_axes(xyz) == (0, 2)
    assert top_view_axes(circle_poses()[:, :3, 3]) == (0, 1)


def test_trajectory_plot_draws_the_stored_alignment_as_it_is():
    gt = circle_poses()[:, :3, 3]
    aligned = gt + np.array([0.0, 0.0, 0.01])  # what the engine stored: already aligned, 1 cm above
    plot = trajectory_plot(_stored(aligned, gt, [1.0] * GT_FRAMES, range(GT_FRAMES)))
    assert plot["axes"] == ["x", "y"]  # the circle lies in z = const: the top view is x-y
    assert plot["frames"] == list(range(GT_FRAMES))
    assert plot["error_cm"] == [1.0] * GT_FRAMES and plot["ate_rmse_cm"] == 1.0  # the stored numbers, not recomputed
    assert np.allclose(plot["gt"], [gt[:, 0], gt[:, 1]]) and np.allclose(plot["estimate"], plot["gt"])


def test_trajectory_plot_keeps_a_frame_without_a_pose_as_a_gap():
    gt = circle_poses()[:, :3, 3]
    aligned = gt.copy()
    aligned[5] = np.nan  # a diverged pose
    plot = trajectory_plot(_stored(aligned, gt, [0.0] * GT_FRAMES, range(GT_FRAMES)))
    assert plot["estimate"][0][5] is None and plot["estimate"][1][5] is None
    assert all(v is not None for i, v in enumerate(plot["estimate"][0]) if i != 5)
    assert json.loads(json.dumps(plot)) == plot  # no NaN left in the JSON


def test_trajectory_plot_without_ground_truth_draws_the_estimate_alone():
    est = estimated_poses(circle_poses())[:, :3, 3]
    plot = trajectory_plot(_stored(est, None, None, range(GT_FRAMES)))
    assert plot["gt"] is None and plot["error_cm"] is None and plot["ate_rmse_cm"] is None
    a, b = ("xyz".index(axis) for axis in plot["axes"])
    assert np.allclose(plot["estimate"], [est[:, a], est[:, b]])


def test_a_trajectory_stored_before_aligned_plots_is_drawn_as_estimated(tmp_path):
    est = estimated_poses(circle_poses())
    write_tum_trajectory(tmp_path / "est.txt", est, np.arange(GT_FRAMES, dtype=float))
    plot = estimate_plot(tmp_path / "est.txt")
    assert plot["gt"] is None and plot["error_cm"] is None
    a, b = ("xyz".index(axis) for axis in plot["axes"])
    assert np.allclose(plot["estimate"], [est[:, a, 3], est[:, b, 3]], atol=1e-6)


def test_compare_cells_judge_by_direction_at_display_precision():
    lower = compare_cells([1.37, 1.31, 1.372, None], [False] * 4, "lower", 2)
    assert [c["verdict"] for c in lower] == ["", "better", "", ""]
    assert [c["delta"] for c in lower] == [None, -0.06, 0.0, None]
    higher = compare_cells([27.88, 27.77, 28.23], [False] * 3, "higher", 2)
    assert [c["verdict"] for c in higher] == ["", "worse", "better"]
    assert higher[2]["delta"] == pytest.approx(0.35)


def test_timings_are_judged_only_against_a_run_on_the_same_hardware():
    from server.routers.pages.compare import same_hardware

    hardware = ["cpu: EPYC 7763 x2", "cpu: EPYC 7763 x2", "cuda: H100", "mixed", None, "unrecorded"]
    assert same_hardware(hardware) == [True, True, False, False, False, False]
    cells = compare_cells([820.0, 900.0, 40.0, 10.0, 5.0, 1.0], [False] * 6, "lower", 0, same_hardware(hardware))
    assert [c["verdict"] for c in cells] == ["", "worse", "", "", "", ""]  # the H100's 40 ms is not "better"
    assert [c["unjudged"] for c in cells] == [False, False, True, True, True, True]
    assert cells[2]["value"] == 40.0 and cells[2]["delta"] is None  # shown, not compared


def test_config_differences_list_only_the_keys_that_differ():
    a = {"field": {"type": "dense", "levels": 2}, "renderer": {"type": "sdf_direct"}, "seed": 1}
    b = {"field": {"type": "hash", "levels": 2}, "renderer": {"type": "sdf_density", "beta": 10.0}, "seed": 1}
    assert config_differences([a, b]) == [
        ("field.type", ['"dense"', '"hash"']),
        ("renderer.beta", ["–", "10.0"]),
        ("renderer.type", ['"sdf_direct"', '"sdf_density"']),
    ]
    assert config_differences([a, a]) == []


def test_format_metric_rounds_to_the_column_precision_and_marks_missing_values():
    assert format_metric(1.005, 2) in ("1.00", "1.01")  # float rounding, as Python prints it
    assert format_metric(287.6, 0) == "288"
    assert format_metric(None, 2) == "–"
    assert format_metric(float("nan"), 2) == "–"
