"""Who may act on a run or see a dataset root: the owner or an admin; every act recorded. Over real HTTP
(tests/support/live.py); a refused request changes nothing and logs no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from server import models
from server.db import session_scope
from tests.support.live import RUN, Live, refused

pytestmark = pytest.mark.usefixtures("no_traceback")


@pytest.mark.services
def test_only_the_owner_or_an_admin_cancels_or_reruns_a_run_and_each_act_is_recorded(live_pg: Live):
    live = live_pg
    run = live.http.post("/api/v1/runs", json=RUN, headers=live.auth).json()
    for action in ("cancel", "rerun"):
        refused(live, "POST", f"/api/v1/runs/{run['id']}/{action}", 403, "only its owner", headers=live.other)
    refused(live, "POST", "/api/v1/runs/999999/cancel", 404, "no run 999999", headers=live.auth)
    assert live.http.get(f"/api/v1/runs/{run['id']}").json()["status"] == "queued"

    cancelled = live.http.post(f"/api/v1/runs/{run['id']}/cancel", headers=live.auth)  # the owner
    assert cancelled.status_code == 202 and cancelled.json()["status"] == "cancelled"
    rerun = live.http.post(f"/api/v1/runs/{run['id']}/rerun", headers=live.admin)  # an admin, on another's run
    assert rerun.status_code == 202
    refused(live, "POST", f"/api/v1/runs/{rerun.json()['id']}/cancel", 403, "only its owner", headers=live.other)

    shown = live.http.get(f"/api/v1/runs/{run['id']}").json()["actions"]
    assert [(a["action"], a["by_admin"]) for a in shown] == [("cancel", False), ("rerun", True)]
    with session_scope(live.api.services.factory) as s:
        acts = s.query(models.RunAction).order_by(models.RunAction.id).all()
        names = {t.id: t.name for t in s.query(models.ApiToken)}
        assert [(a.run_id, names[a.token_id], a.action) for a in acts] == [
            (run["id"], "tester", "cancel"),
            (run["id"], "admin", "rerun"),
        ]
        assert all(a.at is not None for a in acts)


def test_dataset_roots_are_for_admin_tokens_only(live: Live, tiny_root: Path):
    public = live.http.get("/api/v1/datasets").json()
    assert [d["name"] for d in public] == ["tiny"] and public[0]["root"] is None
    assert str(tiny_root) not in live.http.get("/api/v1/datasets", headers=live.auth).text
    assert live.http.get("/api/v1/datasets", headers=live.admin).json()[0]["root"] == str(tiny_root)
    refused(live, "GET", "/api/v1/datasets", 401, "unknown token", headers={"Authorization": "Bearer nsb_x"})
