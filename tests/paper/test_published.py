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
