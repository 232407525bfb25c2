"""The pages' pure helpers on hand-computed cases: trajectory plot data, compare verdicts, config diffs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from engine.metrics.trajectory import write_tum_trajectory
from server.routers.pages import compare_cells, config_differences, format_metric, top_view_axes, trajectory_plot
from web_scene import GT_FRAMES, circle_poses, estimated_poses


class _GroundTruth:
    """The part of engine.data.Sequence that trajectory_plot reads."""

    def __init__(self, poses: np.ndarray, timestamps: np.ndarray | None = None) -> None:
        self.gt_poses, self.timestamps = poses, timestamps

    def __len__(self) -> int:
        return len(self.gt_poses)


def test_top_view_drops_the_axis_the_camera_moves_least_along():
    xyz = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 2.0], [2.0, 0.0, 4.0], [3.0, 0.1, 1.0]])  # y barely changes
    assert top_view_axes(xyz) == (0, 2)
    assert top_view_axes(circle_poses()[:, :3, 3]) == (0, 1)


def test_trajectory_plot_aligns_the_estimate_and_reports_the_exact_error(tmp_path):
    gt = circle_poses()
    write_tum_trajectory(tmp_path / "est.txt", estimated_poses(gt), np.arange(GT_FRAMES, dtype=float))
    plot = trajectory_plot(tmp_path / "est.txt", _GroundTruth(gt))
    assert plot["axes"] == ["x", "y"]
    assert plot["frames"] == list(range(GT_FRAMES))
    # the rigid move is undone exactly; what is left is the +-1 cm height error on every frame
    assert np.allclose(plot["error_cm"], 1.0, atol=1e-9)
    assert plot["ate_rmse_cm"] == pytest.approx(1.0, abs=1e-9)
    assert np.allclose(plot["estimate"], plot["gt"], atol=1e-9)
    assert np.allclose(plot["gt"][0], np.cos(2 * np.pi * np.arange(GT_FRAMES) / GT_FRAMES))


def test_trajectory_plot_without_ground_truth_draws_the_estimate_as_it_is(tmp_path):
    est = estimated_poses(circle_poses())
    write_tum_trajectory(tmp_path / "est.txt", est, np.arange(GT_FRAMES, dtype=float))
    plot = trajectory_plot(tmp_path / "est.txt", None)
    assert plot["gt"] is None and plot["error_cm"] is None
    assert np.allclose(plot["estimate"][0], est[:, 0, 3], atol=1e-6)


def test_trajectory_plot_matches_timestamps_and_keeps_only_matched_frames(tmp_path):
    gt = circle_poses()
    stamps = 100.0 + 0.1 * np.arange(GT_FRAMES)
    rows = np.arange(0, GT_FRAMES, 2)  # an external system that kept every second frame, with timestamps
    write_tum_trajectory(tmp_path / "est.txt", estimated_poses(gt)[rows], stamps[rows] + 0.005)
    plot = trajectory_plot(tmp_path / "est.txt", _GroundTruth(gt, stamps))
    assert plot["frames"] == rows.tolist()
    # every second frame carries the same +1 cm height error: a pure shift, which the alignment removes
    assert np.allclose(plot["error_cm"], 0.0, atol=1e-6)


def test_a_diverged_pose_is_left_out_of_the_plot(tmp_path):
    gt = circle_poses()
    est = estimated_poses(gt)
    est[5] = np.nan
    write_tum_trajectory(tmp_path / "est.txt", est, np.arange(GT_FRAMES, dtype=float))
    plot = trajectory_plot(tmp_path / "est.txt", _GroundTruth(gt))
    assert 5 not in plot["frames"] and len(plot["frames"]) == GT_FRAMES - 1
    assert all(math.isfinite(v) for v in plot["error_cm"])


def test_compare_cells_judge_by_direction_at_display_precision():
    lower = compare_cells([1.37, 1.31, 1.372, None], [False] * 4, "lower", 2)
    assert [c["verdict"] for c in lower] == ["", "better", "", ""]
    assert [c["delta"] for c in lower] == [None, -0.06, 0.0, None]
    higher = compare_cells([27.88, 27.77, 28.23], [False] * 3, "higher", 2)
    assert [c["verdict"] for c in higher] == ["", "worse", "better"]
    assert higher[2]["delta"] == pytest.approx(0.35)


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
