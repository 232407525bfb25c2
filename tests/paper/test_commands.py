"""`nerfslam paper TABLE`: every table end to end on tiny synthetic stand-ins.

Each test checks the layout (the header names the preset and the stand-ins, every printed row is there),
that the published column is published.json's and that ours is the runs' (the metrics.json each run wrote),
never the paper's. The runs are tiny (4 frames of 32x24, a few steps) and share one output folder, so rows
that several tables print (the Dense+Tri 2x8 run) run once.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from engine.cli import main
from engine.paper import published
from engine.paper.tables import TABLES

TINY_LOOP = [
    "mapping.first_iters=3",
    "mapping.iters=1",
    "tracking.iters=1",
    "heldout_frames=1",
    "tracking.pixels=32",
    "tracking.edge_px=2",
    "mapping.pixels=64",
    "mapping.first_pixels=64",
    "sampling.free_samples=6",
    "sampling.surface_samples=3",
    "mesh_voxel_m=0.15",
    "field.fine_cell_m=0.24",
    "device=cpu",
    "threads=1",
]
TINY_EXPLICIT = ["mapping.first_iters=2", "mapping.iters=1", "mapping.rays=256", "field.min_points=1", "device=cpu",
                 "heldout_frames=1", "threads=1", "mesh_voxel_m=0.15"]  # fmt: skip
SYNTHETIC = ["--synthetic", "--synthetic-frames", "4", "--synthetic-size", "32x24", "--eval-samples", "500"]


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("paper")


def run_table(command: str, out: Path, capsys, *extra: str, overrides=TINY_LOOP) -> tuple[int, str, dict]:
    sets = [a for o in overrides for a in ("--set", o)]
    code = main(["paper", command, *SYNTHETIC, "--preset", "quick", "--out", str(out), "--resume", *sets, *extra])
    printed = capsys.readouterr()
    document = json.loads((out / f"{command}.json").read_text()) if (out / f"{command}.json").exists() else {}
    return code, printed.out + printed.err, document


def check_table(command: str, out: Path, text: str, document: dict) -> None:
    spec = TABLES[command]
    table = published.table(spec.key)
    assert "preset quick" in text and "SYNTHETIC STAND-INS" in text
    assert "ours / published / difference" in text
    assert document["data"] == "synthetic" and document["label"] == table.label
    names = [r.name for r in spec.rows] + ([spec.derived_row] if spec.derived_row else [])
    assert [r["row"] for r in document["rows"]] == names
    for name in names:
        assert name in text
    assert (out / f"{command}.csv").read_text().count("\n") == 1 + sum(len(r["ours"]) for r in document["rows"])
    assert r"\begin{tabular}" in (out / f"{command}.tex").read_text()
    by_name = {r.row: r for r in table.rows}
    for row in document["rows"]:
        # the published column is the data file's, cell by cell
        printed = by_name[row["row"]].values if row["row"] in by_name else {}
        assert row["published"] == {k: printed.get(k) for k in row["published"]}
    # ours: the runs' own numbers (each run's stored summary), averaged over the row's sequences
    for spec_row in spec.rows:
        row = next(r for r in document["rows"] if r["row"] == spec_row.name)
        if spec_row.layer is None:
            assert all(v is None for v in row["ours"].values()) and not row["runs"]
            continue
        assert row["runs"], f"{spec_row.name} has no runs"
        for column in spec.columns:
            if spec.by_sequence and column.source:
                assert row["ours"][column.key] is None  # stand-ins are none of the paper's sequences
                continue
            source = spec_row.metric if spec.by_sequence else column.source
            values = [r["summary"][source] for r in row["runs"] if r["summary"].get(source) is not None]
            expected = sum(values) / len(values) * column.scale if values else None
            assert row["ours"][column.key] == (pytest.approx(expected) if expected is not None else None)
        if spec.kind == "run":
            for r in row["runs"]:
                on_disk = json.loads((out / "runs" / spec_row.run / r["sequence"] / "metrics.json").read_text())
                assert on_disk == r["summary"]
    assert "claim:" in text and document["claim"]["published"] is True


def some_ours_differ(document: dict) -> bool:
    """No number of ours is the paper's: at least most of our cells differ from the printed ones."""
    pairs = [
        (row["ours"][k], row["published"][k])
        for row in document["rows"]
        for k in row["ours"]
        if row["ours"][k] is not None and row["published"][k] is not None
    ]
    return bool(pairs) and sum(not math.isclose(a, b) for a, b in pairs) > len(pairs) // 2


@pytest.mark.slow
def test_strategy_runs_the_three_variants_and_the_original(out, capsys):
    code, text, document = run_table("strategy", out, capsys)
    assert code == 0, text
    check_table("strategy", out, text, document)
    assert some_ours_differ(document)
    assert "direction against Original" in text and "Loss variant" in text
    configs = {r: json.loads((out / "runs" / r / "synthetic-lab-0" / "config.json").read_text()) for r in
               ("sampling-variant", "loss-variant", "keyframe-variant", "original")}  # fmt: skip
    assert configs["sampling-variant"]["sampling"]["importance_samples"] == 12
    assert configs["loss-variant"]["loss"]["fs_target"] == 0.1
    assert configs["keyframe-variant"]["mapping"]["keyframe_fraction"] == 1.0
    assert (
        configs["original"]["sampling"]["importance_samples"] == 0 and configs["original"]["loss"]["fs_target"] == 1.0
    )
    assert {c["renderer"]["type"] for c in configs.values()} == {"sdf_density"}
    # a second call resumes: nothing is rerun and the table is the same
    again_code, again, again_doc = run_table("strategy", out, capsys)
    assert again_code == 0 and again.count("kept from an earlier run") == 4
    assert again_doc["rows"] == document["rows"]


@pytest.mark.slow
@pytest.mark.parametrize("command", ["sota", "compute", "acc", "hybrid-time", "tradeoff"])
def test_the_hybrid_and_comparison_tables(command, out, capsys):
    code, text, document = run_table(command, out, capsys)
    assert code == 0, text
    check_table(command, out, text, document)
    assert some_ours_differ(document)


@pytest.mark.slow
def test_map_time_runs_the_explicit_system(out, capsys):
    code, text, document = run_table("map-time", out, capsys, overrides=TINY_EXPLICIT)
    assert code == 0, text
    check_table("map-time", out, text, document)
    explicit = next(r for r in document["rows"] if r["row"] == "Explicit Hybrid Encoding 1x2")
    assert explicit["ours"]["avg"] == pytest.approx(explicit["runs"][0]["summary"]["mapping_ms"] / 1000)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["table2", "table3", "table4"])
def test_the_leaderboards_and_the_initialisation_table(command, out, capsys):
    code, text, document = run_table(command, out, capsys)
    assert code == 0, text
    check_table(command, out, text, document)
    assert some_ours_differ(document)


def test_table1_prints_every_f_and_g_with_its_parameters(tmp_path, capsys):
    assert main(["paper", "table1", "--preset", "quick", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    for label in ("MLP", "Dense", "Sparse", "Tri.", "Fact.", "SDF(direct)", "SDF(density)", "SDF(surface)"):
        assert label in text
    rows = json.loads((tmp_path / "table1.json").read_text())["rows"]
    hashed = next(r for r in rows if r["type"] == "hash")
    assert hashed["parameters"]["log2_table_size"] == 14  # quick's, not the paper's 2^19
    assert next(r for r in rows if r["type"] == "sdf_density")["parameters"]["beta"] == 10.0
    assert (tmp_path / "table1.tex").read_text().count(r"\\") == 1 + len(rows)


def test_a_missing_dataset_names_the_sequences_and_the_command(tmp_path, capsys):
    code = main(["paper", "table4", "--dataset-root", str(tmp_path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "breakfast_room" in err and "whiteroom" in err
    assert "nerfslam datasets fetch neuralrgbd" in err and "--synthetic" in err and "datasets register" in err
    assert not (tmp_path / "out").exists()  # nothing ran


def test_an_override_that_no_row_has_is_an_error(tmp_path, capsys):
    code = main(["paper", "map-time", *SYNTHETIC, "--set", "tracking.iters=2", "--out", str(tmp_path)])
    assert code == 2 and "tracking.iters: not a key of any row" in capsys.readouterr().err


def test_via_and_synthetic_exclude_each_other(tmp_path, capsys):
    code = main(["paper", "strategy", "--synthetic", "--via", "http://127.0.0.1:9", "--out", str(tmp_path)])
    assert code == 2 and "choose one" in capsys.readouterr().err


def test_the_paper_sequences_are_found_by_folder_name_under_the_roots(tmp_path):
    from engine.paper.runner import MissingSequences, find_sequences
    from engine.paper.tables import NEURALRGBD, REPLICA

    for folder in ("replica/Replica/room0", "replica/Replica/office1"):  # the layout `datasets fetch` unpacks
        (tmp_path / folder / "results").mkdir(parents=True)
        (tmp_path / folder / "traj.txt").write_text("")
    found = find_sequences({REPLICA: ("room0", "office1")}, [tmp_path])
    assert found[("replica", "room0")].path == tmp_path / "replica/Replica/room0"
    assert not found[("replica", "office1")].synthetic
    with pytest.raises(MissingSequences) as missing:
        find_sequences({REPLICA: ("room0", "room1"), NEURALRGBD: ("br",)}, [tmp_path])
    text = str(missing.value)
    assert "Replica: room1;" in text and "NeuralRGBD: breakfast_room;" in text and "room0" not in text


def test_an_unknown_row_is_an_error_naming_the_rows(tmp_path, capsys):
    code = main(["paper", "strategy", *SYNTHETIC, "--row", "Orignal", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "--row 'Orignal'" in err and "Original" in err and not (tmp_path / "synthetic").exists()
