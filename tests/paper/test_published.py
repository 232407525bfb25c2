"""The published numbers: cells read back as the paper prints them, and every row keyed to its table."""

from engine.paper import published


def test_table3_cells_as_printed():
    t = published.table("table3")
    assert t.label == "tab:main_leaderboard" and t.scenario == "lab"
    assert len(t.rows) == 15  # 3 G x 5 F
    dense_density = t.row_for("dense", "sdf_density")
    assert dense_density is not None and dense_density.row == "SDF(density) / Dense"
    assert dense_density.values["ate_cm"] == 1.31 and dense_density.values["mapping_ms"] == 585
    assert dense_density.top_mark == 2 and dense_density.marks["ate_cm"] == "best"
    surface_hash = t.row_for("hash", "sdf_surface")
    assert surface_hash is not None and surface_hash.values["ate_cm"] == 176.68 and not surface_hash.marks


def test_table4_hybrid_row_and_third_marks():
    t = published.table("table4")
    assert t.scenario == "practical" and len(t.rows) == 12  # 2 G x 6 F
    hybrid = t.row_for("dense+tri", "sdf_direct")
    assert hybrid is not None and hybrid.values == {
        "acc_cm": 2.40,
        "comp_cm": 4.64,
        "comp_ratio": 83.48,
        "ate_cm": 1.86,
        "procedural_psnr": 25.25,
        "procedural_depth_l1_cm": 1.68,
    }
    dense = t.row_for("dense", "sdf_direct")
    assert dense is not None and dense.marks["procedural_psnr"] == "third"


def test_board_rows_add_the_baselines_of_their_scenario():
    lab = published.for_scenario("lab")
    assert [r.method for r in lab if r.is_baseline] == ["NICE-SLAM"]
    assert len([r for r in lab if not r.is_baseline]) == 15
    co_slam = next(r for r in published.for_scenario("practical") if r.is_baseline)
    assert co_slam.method == "Co-SLAM" and co_slam.values["ate_cm"] is None and co_slam.extra["res_x_dim"] == "16x2"
    assert published.for_scenario("demo-lab") == []


def test_every_quantitative_table_is_in_the_data_file():
    assert set(published.tables()) == {
        "table2",
        "table3",
        "table4",
        "sota",
        "compute",
        "acc",
        "strategy",
        "map_time",
        "hybrid_time",
        "tradeoff",
    }


def test_table2_rows_are_f_by_structure_with_free_columns():
    t = published.table("table2")
    assert t.label == "tab:coupling_F" and t.free_columns and t.sequences == ("room0",)
    assert len(t.rows) == 15 and t.columns == ("psnr", "depth_l1_cm", "time_s")
    sparse = t.row_named("Sparse / Decoupled")
    assert (sparse.field, sparse.structure) == ("hash", "decoupled")
    assert sparse.values == {"psnr": 30.42, "depth_l1_cm": 0.99, "time_s": 32.72}
    assert sparse.marks == {"psnr": "best", "time_s": "best"}


def test_supplementary_tables_as_printed():
    compute = published.table("compute")
    assert compute.row_named("Hybrid(Dense+Tri) 2x8").values["model_mb"] == 1364.28
    assert compute.row_named("Co-SLAM* 16x2").is_baseline
    assert published.table("acc").row_named("Hybrid(Hash+Tri) 16x2").values["comp_ratio"] == 83.83
    strategy = published.table("strategy")
    assert [r.row for r in strategy.rows] == ["Sampling variant", "Loss variant", "Keyframe variant", "Original"]
    assert strategy.row_named("Loss variant").values["procedural_depth_l1_cm"] == 85.5
    assert strategy.row_named("Loss variant").extra["arrows"] == "down down up up"
    map_time = published.table("map_time")
    assert map_time.free_columns and map_time.unit == "s" and map_time.columns[-1] == "avg"
    assert map_time.row_named("Explicit Hybrid Encoding 1x2").values["avg"] == 1.14
    hybrid_time = published.table("hybrid_time")
    assert len(hybrid_time.sequences) == 7 and hybrid_time.columns[:2] == ("br", "ck")
    assert hybrid_time.row_named("Mapping / Dense+Tri 2x8").values["ck"] == 2441
    assert hybrid_time.row_named("Tracking / Hash+Tri 2x8").extra["timing"] == "tracking_ms"
    assert published.table("tradeoff").rows[0].values == {"memory_saving_percent": 87.93, "ate_increase_mm": 1.0}


def test_the_boards_rows_are_unchanged_by_the_new_tables():
    # the runtime and supplementary tables name no scenario, so no board shows their rows
    assert len(published.for_scenario("lab")) == 16 and len(published.for_scenario("practical")) == 13
