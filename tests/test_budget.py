"""engine/budget.py on hand-computed cases: the field counted on the meta device, the mesh grid, the limits."""

from __future__ import annotations

import numpy as np
import pytest

from engine.budget import MESH_BYTES_PER_POINT, TRAINING_COPIES, estimate, mesh_points, over_budget
from engine.config import load_config
from engine.fields import build_field

UNIT = [[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]


def _dense(cell: float):
    return load_config(
        preset="quick",
        overrides=["field.type=dense", "field.levels=1", f"field.coarse_cell_m={cell}", f"field.fine_cell_m={cell}"],
    )


def test_mesh_points_are_the_extractors_samples():
    # 1 x 2 x 3 m at 0.5 m: 2, 4 and 6 cells, so 3 * 5 * 7 samples
    assert mesh_points([[0, 1], [0, 2], [0, 3]], 0.5) == 105
    # a 0.3 m axis at 1 m still has one cell (two samples)
    assert mesh_points([[0, 0.3], [0, 1], [0, 1]], 1.0) == 8


def test_a_dense_grid_adds_its_vertices_times_features():
    coarse, fine = estimate(_dense(0.5), UNIT), estimate(_dense(0.25), UNIT)
    features = _dense(0.5).field.feature_dim
    # one level: (2+1)^3 = 27 vertices at 0.5 m, (4+1)^3 = 125 at 0.25 m; the decoders are the same
    assert fine.parameters - coarse.parameters == (125 - 27) * features
    assert fine.parameter_bytes - coarse.parameter_bytes == 4 * (125 - 27) * features


def test_the_meta_count_equals_the_built_field():
    config = load_config(preset="quick", overrides=["field.type=hash", "field.log2_table_size=8"])
    built = build_field(config.field, UNIT)
    assert estimate(config, UNIT).parameters == sum(p.numel() for p in built.parameters())


def test_the_explicit_field_by_hand():
    config = load_config(
        preset="quick",
        overrides=[
            "field.type=explicit",
            "poses.source=gt",
            "field.fine_cell_m=0.5",
            "field.feature_dim=2",
            "field.decoder_hidden=4",
            "field.max_vertices=1000",
        ],
    )
    found = estimate(config, UNIT)
    # grid 27 vertices x 2; MLPs on 2 + 3 inputs: 5*4 + 4*1 and 5*4 + 4*3 (no biases); 1000 priors
    assert found.parameters == 54 + 24 + 32 + 1000
    assert found.buffer_bytes == 2 * 1000  # two bool flags per vertex
    assert found.mesh_points == 0


def test_over_budget_names_the_key_the_memory_and_the_limit():
    config = _dense(0.5)
    found = estimate(config, UNIT)
    assert over_budget(config, UNIT, 1e9) == []
    limit = TRAINING_COPIES * found.parameter_bytes - 1  # one byte short of the field's training memory
    [(key, message)] = [i for i in over_budget(config, UNIT, limit) if i[0].startswith("field")]
    assert key == "field.fine_cell_m" and f"{found.parameters} parameters" in message and "limit" in message
    tiny_voxel = load_config(preset="quick", overrides=["mesh_voxel_m=0.001"])
    issues = dict(over_budget(tiny_voxel, UNIT, 1e9))
    points = 1001**3
    assert f"{points} points" in issues["mesh_voxel_m"]
    assert f"{MESH_BYTES_PER_POINT * points / 1e9:.3g} GB" in issues["mesh_voxel_m"]


def test_a_cell_too_small_to_build_is_named_from_its_count():
    config = _dense(1e-9)
    [(key, message), *_] = over_budget(config, UNIT, 8e9)
    assert key in ("field.coarse_cell_m", "field.fine_cell_m") and "1e+27 cells" in message


def test_a_huge_prior_table_names_max_vertices():
    config = load_config(
        preset="quick", overrides=["field.type=explicit", "poses.source=gt", "field.max_vertices=1000000000000"]
    )
    [(key, message)] = over_budget(config, UNIT, 8e9)
    assert key == "field.max_vertices" and "above the limit of 8 GB" in message


@pytest.mark.parametrize("bound", [[[0, 1], [0, 1]], [[0, 1], [1, 0], [0, 1]], [[0, float("nan")], [0, 1], [0, 1]]])
def test_a_bad_box_is_refused(bound):
    with pytest.raises(ValueError, match="bound must be"):
        estimate(_dense(0.5), bound)


@pytest.fixture(scope="module")
def unpublished_room(tmp_path_factory):
    """A generated lab sequence: no published box, so a run estimates its box from the depth."""
    from engine.data.synthetic.generate import generate_scene

    return generate_scene(tmp_path_factory.mktemp("room"), "lab", 10, 32, 24, seed=1, fmt="replica", progress=False)


def test_a_run_checks_the_budget_once_its_box_is_estimated_before_allocating_anything(unpublished_room):
    from engine import load_config, run_sequence
    from engine.data import open_sequence
    from engine.errors import UserError

    sequence = open_sequence(unpublished_room)
    assert sequence.bound is None
    progress = []
    config = load_config("quick", overrides=["field.type=dense", "field.fine_cell_m=0.002"])
    with pytest.raises(UserError) as refused:
        run_sequence(config, sequence, on_progress=progress.append, max_model_bytes=8e9)
    assert "field.fine_cell_m: the field would hold" in str(refused.value)
    assert "above the limit of 8 GB" in str(refused.value) and "(scene box estimated)" in str(refused.value)
    assert progress == []  # refused before the first frame


def test_the_largest_room_box_holds_the_estimated_box_of_a_generated_room(unpublished_room):
    """The service sizes synthetic sequences by largest_room_box before they are generated; it must not be
    smaller than the box a run then estimates."""
    from engine.data import open_sequence
    from engine.data.synthetic.scene import largest_room_box
    from engine.slam.bounds import MARGIN_M, estimate_bound

    sequence = open_sequence(unpublished_room)
    frames = np.arange(len(sequence))
    estimated = estimate_bound(sequence, frames, sequence.gt_poses[frames])
    largest = largest_room_box(MARGIN_M)
    assert (largest[:, 0] <= estimated[:, 0]).all() and (estimated[:, 1] <= largest[:, 1]).all()
    assert np.allclose(largest, [[-2.95, 2.95], [-2.4, 2.4], [-0.25, 3.05]])
