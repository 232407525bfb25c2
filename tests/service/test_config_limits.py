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
