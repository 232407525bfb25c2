"""The study commands on a tiny synthetic sequence: the tables' layout and their numbers' sanity."""

import math

import pytest

from engine.cli import UserError, main
from engine.data.synthetic import generate_scene
from engine.studies import base_config, parse_variant, tradeoff_study

# a few cheap steps: the studies' plumbing is under test here, not the paper's numbers
TINY = [
    "field.fine_cell_m=0.25", "field.coarse_cell_m=0.5", "sampling.free_samples=6", "sampling.surface_samples=4",
    "mapping.first_pixels=64", "mapping.pixels=64", "mapping.iters=1", "mapping.every=2", "mapping.first_iters=2",
    "tracking.iters=1", "tracking.pixels=32", "tracking.edge_px=2", "mesh_voxel_m=0.25", "heldout_frames=0",
    "max_frames=3",
]  # fmt: skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return generate_scene(tmp_path_factory.mktemp("synth"), "lab", 3, 32, 24, 5, "replica", progress=False)


def test_study_init_prints_every_field_and_structure(dataset, capsys):
    args = ["study", "init", "--dataset", str(dataset), "--iters", "2", "--frame", "1"]
    assert main(args + [arg for item in TINY for arg in ("--set", item)]) == 0
    lines = capsys.readouterr().out.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["F", "Structure"])
    rows = [line.split() for line in lines[header + 2 : header + 17]]
    assert [r[0] for r in rows] == [f for f in ("MLP", "Dense", "Sparse", "Tri.", "Fact.") for _ in range(3)]
    assert [r[1] for r in rows] == ["Coupled(base)", "Coupled", "Decoupled"] * 5
    for _, _, psnr, depth_l1, seconds in rows:
        assert 0 < float(psnr) < 60 and 0 <= float(depth_l1) < 1000 and float(seconds) > 0


def test_study_init_refuses_a_frame_outside_the_sequence(dataset, capsys):
    assert main(["study", "init", "--dataset", str(dataset), "--frame", "7", "--iters", "1"]) == 2
    assert "--frame 7" in capsys.readouterr().err


@pytest.mark.slow
def test_tradeoff_runs_each_variant_and_reports_size_and_memory(dataset):
    rows = tradeoff_study(dataset, base_config(None, TINY), ["hash+tri:2x2", "dense+tri:2x4"])
    assert [(r.variant, r.levels, r.feature_dim) for r in rows] == [
        ("Hybrid(Hash+Tri)", 2, 2),
        ("Hybrid(Dense+Tri)", 2, 4),
    ]
    for row in rows:
        assert row.model_mb > 0 and row.peak_memory_mb > 0
        assert math.isfinite(row.ate_cm) and math.isfinite(row.psnr) and math.isfinite(row.depth_l1_cm)
    assert rows[1].model_mb > rows[0].model_mb  # twice the feature dims of a dense grid


def test_variant_syntax():
    assert parse_variant("hash+tri:16x2") == ("hash+tri", 16, 2)
    with pytest.raises(UserError, match="TYPE:LEVELSxDIM"):
        parse_variant("dense:2x2")


def test_study_rows_get_the_presets_keys_for_their_field_type():
    """A study row of the quick preset runs the F the quick leaderboard runs (presets.QUICK_FIELD_TYPES),
    and an override still wins over such a key."""
    base = base_config("quick", ["sampling.free_samples=6"])
    mlp = base.config({"field": {"type": "mlp", "structure": "coupled"}})
    hashed = base.config({"field": {"type": "hash", "structure": "decoupled"}})
    assert (mlp.field.width, hashed.field.log2_table_size, hashed.field.fine_cell_m) == (128, 14, 0.06)
    assert mlp.sampling.free_samples == 6
    assert (
        base_config("quick", ["field.type=mlp", "field.width=64"]).config({"field": {"type": "mlp"}}).field.width == 64
    )
    assert base_config(None, []).config({"field": {"type": "mlp"}}).field.width == 256  # paper: no such keys
