"""The explicit system end to end in mapping mode on a tiny synthetic sequence."""

import math

import numpy as np
import pytest

from engine.config import ConfigError, validate_config
from engine.data import open_sequence
from engine.data.synthetic import generate_scene
from engine.metrics.evaluate import load_trajectory_for
from engine.metrics.trajectory import write_tum_trajectory
from engine.slam.loop import run_sequence

FIELD = {
    "type": "explicit",
    "fine_cell_m": 0.1,  # a coarse grid keeps the dense table tiny
    "min_points": 1,  # at 48 x 36 pixels a 10 cm voxel holds only a few depth points
}
MAPPING = {"first_iters": 6, "iters": 2, "rays": 128}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    root = generate_scene(tmp_path_factory.mktemp("synth"), "lab", 4, 48, 36, 3, "replica", progress=False)
    return open_sequence(root)


def config(**changes):
    return validate_config(
        {
            "field": FIELD,
            "mapping": MAPPING,
            "poses": {"source": "gt"},
            "truncation_m": 0.05,
            "heldout_frames": 1,
            **changes,
        }
    )


def test_mapping_with_ground_truth_poses_keeps_them_exactly(sequence, tmp_path):
    progress = []
    result = run_sequence(config(), sequence, on_progress=progress.append)
    assert result.status == "succeeded" and result.error is None
    assert result.frame_indices.tolist() == [0, 1, 2, 3]
    assert np.array_equal(result.trajectory, sequence.gt_poses[:4])  # bit for bit
    assert np.array_equal(result.raw_trajectory, sequence.gt_poses[:4])
    assert result.keyframes[0] == 0
    assert len(result.mapping_ms) == 4 and result.tracking_ms == []
    assert [p.stage for p in progress] == ["mapping"] * 4 and progress[-1].ate_cm == pytest.approx(0.0, abs=1e-9)
    assert math.isfinite(result.procedural["psnr"]) and math.isfinite(result.procedural["depth_l1_cm"])
    assert len(result.curves["psnr"]) >= 6  # the first frame's steps at least
    assert result.mesh is not None and len(result.mesh.faces) > 0
    # model size = dense grid (vertices per axis = cells + 1, 2 features) + 2 MLPs + the prior table
    cells = np.ceil((result.bound[:, 1] - result.bound[:, 0]) / 0.1 - 1e-6)
    grid = np.prod(cells + 1) * 2
    mlps = (5 * 32 + 32 * 1) + (5 * 32 + 32 * 3)
    assert result.model_mb == pytest.approx((grid + mlps + 200_000) * 4 / 2**20)
    written = result.write(tmp_path)
    assert written["mesh"].exists() and written["trajectory_tum"].exists()
    assert result.summary().frames == 4


def test_mapping_from_a_trajectory_file_uses_the_file_poses(sequence, tmp_path):
    shifted = sequence.gt_poses[:4].copy()
    shifted[:, :3, 3] += [0.05, 0.0, -0.02]
    path = tmp_path / "external.txt"
    write_tum_trajectory(path, shifted, np.arange(4.0))
    result = run_sequence(config(poses={"source": "file", "path": str(path)}), sequence)
    expected, frames = load_trajectory_for(sequence, path)
    assert result.status == "succeeded" and result.frame_indices.tolist() == frames.tolist()
    assert np.array_equal(result.trajectory, expected)
    assert np.allclose(result.trajectory, shifted, atol=1e-6)


@pytest.mark.parametrize(
    "changes, key",
    [({"poses": {"source": "track"}}, "poses.source"), ({"renderer": {"type": "sdf_surface"}}, "renderer.type")],
)
def test_configs_the_explicit_system_cannot_run_are_refused(sequence, changes, key):
    with pytest.raises(ConfigError, match=key):
        run_sequence(config(**changes), sequence)


@pytest.mark.parametrize(
    "override, key",
    [("tracking.iters=3", "tracking"), ("sampling.free_samples=8", "sampling"), ("mapping.every=2", "mapping.every")],
)
def test_keys_of_the_slam_loop_are_errors_for_the_explicit_system(override, key):
    """The explicit system has its own protocol: a key it does not read is refused, naming the key."""
    from engine.config import load_config

    with pytest.raises(ConfigError) as caught:
        load_config("quick", overrides=["field.type=explicit", "poses.source=gt", override])
    assert [path for path, _ in caught.value.issues] == [key]
    assert key in str(caught.value)


def test_a_preset_applies_to_the_explicit_system_without_its_loop_sections():
    from engine.config import ExplicitExperiment, load_config

    config = load_config("quick", overrides=["field.type=explicit", "poses.source=gt", "mapping.iters=3"])
    assert isinstance(config, ExplicitExperiment)
    assert config.mapping.iters == 3 and config.mesh_voxel_m == 0.04  # quick's common key still applies
