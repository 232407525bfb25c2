"""Per-user limits (server/quotas.py, docs/rest.md "Quotas and rate limits"): a write burst over the per-minute
limit and the run quotas get 429 naming the limit, counted in the database across API processes, and store
nothing. PostgreSQL, over real HTTP (uvicorn on loopback)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from server.app import create_app
from tests.support.live import RUN, refused
from tests.support.live import Live, serve

pytestmark = pytest.mark.services


def _submit(live: Live, headers: dict, **body) -> dict:
    resp = live.http.post("/api/v1/runs", json={**RUN, **body}, headers=headers)
    assert resp.status_code == 202, resp.text
    return resp.json()


def test_a_write_burst_over_the_limit_gets_429_with_retry_after_across_processes(live_pg: Live, pg_settings):
    live = live_pg
    tester = live.user_id("tester")
    resp = live.http.patch(f"/api/v1/users/{tester}", json={"max_writes_per_minute": 4}, headers=live.admin)
    assert resp.status_code == 200 and resp.json()["max_writes_per_minute"] == 4
    # a second API process on the same database: the limit is counted in the database, not in either process
    other_process = SimpleNamespace(app=create_app(pg_settings))
    with serve(other_process) as second_base:
        import httpx

        with httpx.Client(base_url=second_base, timeout=30) as second:
            for client in (live.http, second, live.http, second):
                assert client.post("/api/v1/runs", json=RUN, headers=live.auth).status_code == 202
            for client in (live.http, second):
                before = live.state()
                over = client.post("/api/v1/runs", json=RUN, headers=live.auth)
                assert over.status_code == 429, over.text
                assert "max_writes_per_minute" in over.json()["detail"] and "4 write requests a minute" in over.text
                assert 1 <= int(over.headers["Retry-After"]) <= 60
                assert live.state() == before
    # another user is not limited by tester's burst
    assert live.http.post("/api/v1/runs", json=RUN, headers=live.other).status_code == 202


def test_run_quotas_refuse_with_429_naming_the_quota_and_store_nothing(live_pg: Live):
    live = live_pg
    tester = live.user_id("tester")
    live.http.patch(f"/api/v1/users/{tester}", json={"max_active_runs": 1, "max_runs_per_day": 2}, headers=live.admin)
    first = _submit(live, live.auth)
    over = refused(live, "POST", "/api/v1/runs", 429, "max_active_runs", json=RUN, headers=live.auth)
    assert int(over.headers["Retry-After"]) == 60
    assert live.http.post(f"/api/v1/runs/{first['id']}/cancel", headers=live.auth).status_code == 202
    rerun = live.http.post(f"/api/v1/runs/{first['id']}/rerun", headers=live.auth)  # run 2 of the day
    assert rerun.status_code == 202
    live.http.post(f"/api/v1/runs/{rerun.json()['id']}/cancel", headers=live.auth)
    over = refused(
        live,
        "POST",
        "/api/v1/runs",
        429,
        "may start 2 runs in 24 hours (max_runs_per_day)",
        json=RUN,
        headers=live.auth,
    )
    assert 86_000 < int(over.headers["Retry-After"]) <= 86_400
    refused(live, "POST", f"/api/v1/runs/{rerun.json()['id']}/rerun", 429, "max_runs_per_day", headers=live.auth)
    # an admin's rerun of the user's run is recorded, not counted against the user
    assert live.http.post(f"/api/v1/runs/{rerun.json()['id']}/rerun", headers=live.admin).status_code == 202


def test_a_user_without_limits_is_not_counted_and_a_limit_set_later_counts_from_then(live_pg: Live):
    """0 is no limit: such a user's writes and runs take no lock and store no write count; a limit an admin sets
    holds from the user's next request."""
    from sqlalchemy import func, select

    from server import models
    from server.db import session_scope

    live = live_pg
    tester = live.user_id("tester")
    unlimited = {"max_writes_per_minute": 0, "max_active_runs": 0, "max_runs_per_day": 0}
    assert live.http.patch(f"/api/v1/users/{tester}", json=unlimited, headers=live.admin).status_code == 200

    def counted() -> int:
        with session_scope(live.api.services.factory) as s:
            return s.scalar(
                select(func.count()).select_from(models.WriteRequest).where(models.WriteRequest.user_id == tester)
            )

    for _ in range(3):
        _submit(live, live.auth)
    assert counted() == 0
    resp = live.http.patch(f"/api/v1/users/{tester}", json={"max_writes_per_minute": 2}, headers=live.admin)
    assert resp.status_code == 200
    _submit(live, live.auth)
    _submit(live, live.auth)
    assert counted() == 2
    refused(live, "POST", "/api/v1/runs", 429, "2 write requests a minute", json=RUN, headers=live.auth)
