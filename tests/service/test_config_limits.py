"""What a submitted config may ask: no server file by path, nothing past the memory budget (docs/rest.md, "Submit,
follow, cancel, rerun")."""

from __future__ import annotations


import pytest

from tests.support.live import RUN, Live, refused

pytestmark = pytest.mark.usefixtures("no_traceback")


def test_a_config_may_not_name_a_server_file(live: Live):
    overrides = ["poses.source=file", "poses.path=/etc/shadow"]
    resp = refused(
        live,
        "POST",
        "/api/v1/runs",
        422,
        "config.poses.source",
        json={**RUN, "overrides": overrides},
        headers=live.auth,
    )
    assert {d["field"] for d in resp.json()["detail"]} == {"config.poses.source", "config.poses.path"}
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        422,
        "reads a trajectory from the server",
        json={**RUN, "overrides": overrides},
    )


@pytest.mark.parametrize(
    ("overrides", "field", "says"),
    [
        (["mesh_voxel_m=0.000000001"], "config.mesh_voxel_m", "points over this scene's box"),
        (["field.fine_cell_m=0.000000001"], "config.field.fine_cell_m", "cells over this scene's box"),
        (["field.fine_cell_m=0.002"], "config.field.fine_cell_m", "with gradients and Adam moments"),
        (["tracking.pixels=1000000"], "config.tracking.pixels", "rays of 32 samples hold"),
        (["mapping.pixels=1000000"], "config.mapping.pixels", "rays of 32 samples hold"),
        (["mapping.first_pixels=1000000"], "config.mapping.first_pixels", "in one step, beside the field's"),
    ],
)
def test_a_config_past_the_memory_budget_gets_422_naming_key_memory_and_limit(
    live: Live, overrides: list[str], field: str, says: str
):
    body = {**RUN, "overrides": ["bound=[[0, 4], [0, 4], [0, 4]]", *overrides]}
    for path, headers in (("/api/v1/runs/validate", {}), ("/api/v1/runs", live.auth)):
        resp = refused(live, "POST", path, 422, says, json=body, headers=headers)
        [entry, *_] = resp.json()["detail"]
        assert entry["field"] == field and "GB" in entry["msg"] and "above the limit of 8 GB" in entry["msg"]
    fits = {**RUN, "overrides": ["bound=[[0, 4], [0, 4], [0, 4]]"]}
    assert live.http.post("/api/v1/runs/validate", json=fits).status_code == 200


def test_a_synthetic_scenario_is_budgeted_by_its_largest_room_before_it_is_generated(live: Live):
    """demo-lab has no published box and no sequence on disk yet: the budget uses the generator's largest room."""
    body = {**RUN, "scenario": "demo-lab", "overrides": ["field.type=dense", "field.fine_cell_m=0.002"]}
    for path, headers in (("/api/v1/runs/validate", {}), ("/api/v1/runs", live.auth)):
        resp = refused(live, "POST", path, 422, "with gradients and Adam moments", json=body, headers=headers)
        [entry, *_] = resp.json()["detail"]
        assert entry["field"] == "config.field.fine_cell_m" and "(sequence room-a;" in entry["msg"]
    assert not (live.api.services.settings.generated_root / "demo-lab").exists()
    fits = {**RUN, "scenario": "demo-lab", "overrides": ["field.type=dense"]}
    assert live.http.post("/api/v1/runs/validate", json=fits).status_code == 200


def test_each_step_counts_its_rays_and_samples_against_the_budget():
    """The ray and sample tensors of one step grow with its rays and its samples per ray, by what the field's
    forward keeps per sample (an MLP far more than a grid), and the paper's presets fit the default 8 GB."""
    from engine.budget import over_budget, step_bytes
    from engine.config import overrides_layer, resolve_preset, validate_config

    box = [[-3, 3], [-3, 3], [-1.5, 1.5]]

    def config(*overrides: str):
        return validate_config(resolve_preset("paper", overrides_layer(list(overrides))))

    base = step_bytes(config("field.type=dense"), box)
    doubled = step_bytes(config("field.type=dense", "tracking.pixels=2048"), box)
    assert doubled["tracking.pixels"] == 2 * base["tracking.pixels"]
    assert doubled["mapping.first_pixels"] == base["mapping.first_pixels"]
    fewer = step_bytes(config("field.type=dense", "sampling.free_samples=18"), box)  # 30 samples instead of 60
    assert 2 * fewer["mapping.pixels"] == base["mapping.pixels"]
    assert step_bytes(config("field.type=mlp"), box)["tracking.pixels"] > 5 * base["tracking.pixels"]
    for field in ("dense", "hash", "triplane", "mlp"):
        assert over_budget(config(f"field.type={field}"), box, 8e9) == []
