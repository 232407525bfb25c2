"""The users resource (server/routers/api/users.py, docs/rest.md "Users, tokens, limits"): users own their runs,
tokens have scopes and expiry, private runs stay hidden and anonymous ones name nobody, and the `users` and
`tokens` commands. PostgreSQL, over real HTTP (uvicorn on loopback); a refused request changes no row and no
file (tests/support/live.py's `refused`). The per-user limits are tests/service/test_quotas.py."""

from __future__ import annotations

import csv
import io
import time
from types import SimpleNamespace

import pytest
from sqlalchemy import select

from server import models
from server.app import create_app
from server.db import session_scope
from tests.support.live import RUN, refused
from tests.support.live import Live, serve
from tests.support.service import finish_with_results

pytestmark = pytest.mark.services


def _submit(live: Live, headers: dict, **body) -> dict:
    resp = live.http.post("/api/v1/runs", json={**RUN, **body}, headers=headers)
    assert resp.status_code == 202, resp.text
    return resp.json()


def _run_row(live: Live, run_id: int) -> tuple:
    with session_scope(live.api.services.factory) as s:
        run = s.get(models.Run, run_id)
        return run.status, run.submission.visibility, len(run.submission.runs), len(run.actions)


def test_another_user_cannot_see_cancel_rerun_or_publish_a_private_run(live_pg: Live):
    live = live_pg
    private = _submit(live, live.auth, visibility="private")
    public = _submit(live, live.auth, method_name="public one")
    assert private["visibility"] == "private" and private["submitter"] == "tester"
    before = _run_row(live, private["id"])

    # another user: the private run does not exist for them, reads and writes alike
    for method, path in [
        ("GET", f"/api/v1/runs/{private['id']}"),
        ("GET", f"/api/v1/runs/{private['id']}/results"),
        ("POST", f"/api/v1/runs/{private['id']}/cancel"),
        ("POST", f"/api/v1/runs/{private['id']}/rerun"),
        ("POST", f"/api/v1/runs/{private['id']}/publish"),
    ]:
        refused(live, method, path, 404, f"no run {private['id']}", headers=live.other)
    assert live.http.get(f"/runs/{private['id']}", headers=live.other).status_code == 404  # the page too
    assert live.http.get(f"/runs/{private['id']}").status_code == 404  # and a visitor
    listed = live.http.get("/api/v1/runs", headers=live.other).json()
    assert [r["id"] for r in listed["items"]] == [public["id"]] and listed["total"] == 1
    assert private["id"] not in [r["id"] for r in live.http.get("/api/v1/runs").json()["items"]]
    assert f"/runs/{private['id']}" not in live.http.get("/runs").text

    # a public run of another user: visible, but writes are 403
    for action in ("cancel", "rerun", "publish"):
        refused(
            live, "POST", f"/api/v1/runs/{public['id']}/{action}", 403, "belongs to another user", headers=live.other
        )
    assert _run_row(live, private["id"]) == before
    assert _run_row(live, public["id"]) == ("queued", "public", 1, 0)

    # the owner and an admin see it
    assert live.http.get(f"/api/v1/runs/{private['id']}", headers=live.auth).status_code == 200
    mine = live.http.get("/api/v1/runs", headers=live.admin).json()
    assert {r["id"] for r in mine["items"]} == {private["id"], public["id"]}


def test_an_admin_act_on_another_users_run_is_recorded_and_shown(live_pg: Live):
    live = live_pg
    run = _submit(live, live.auth, visibility="private")
    published = live.http.post(
        f"/api/v1/runs/{run['id']}/publish", json={"visibility": "anonymous"}, headers=live.admin
    )
    assert published.status_code == 200, published.text
    assert published.json()["visibility"] == "anonymous"
    cancelled = live.http.post(f"/api/v1/runs/{run['id']}/cancel", headers=live.auth)  # the owner
    assert cancelled.status_code == 202
    refused(
        live,
        "POST",
        f"/api/v1/runs/{run['id']}/publish",
        409,
        "more public visibility only",
        json={"visibility": "anonymous"},
        headers=live.auth,
    )

    shown = live.http.get(f"/api/v1/runs/{run['id']}").json()
    assert [(a["action"], a["by_admin"], a["by"], a["detail"]) for a in shown["actions"]] == [
        ("publish", True, "admin", "private -> anonymous"),
        ("cancel", False, None, None),  # an owner's act does not name the anonymous submitter
    ]
    with session_scope(live.api.services.factory) as s:
        acts = s.scalars(select(models.RunAction).order_by(models.RunAction.id)).all()
        assert [(a.user.name, a.action, a.as_admin) for a in acts] == [
            ("admin", "publish", True),
            ("tester", "cancel", False),
        ]
        assert all(a.at is not None and a.token_id is not None for a in acts)
    page = live.http.get(f"/runs/{run['id']}").text
    assert "publish (private -&gt; anonymous)" in page and "by admin admin" in page and "by its submitter" in page
    assert "tester" not in page  # anonymous: the page names no submitter


def test_expired_and_revoked_tokens_get_401_saying_why(live_pg: Live):
    live = live_pg
    made = live.http.post("/api/v1/tokens", json={"name": "ci", "expires_in_days": 2 / 86400}, headers=live.auth)
    assert made.status_code == 201, made.text
    expiring = made.json()
    assert expiring["user"] == "tester" and expiring["scopes"] == ["submit"] and expiring["token"].startswith("nsb_")
    short = {"Authorization": f"Bearer {expiring['token']}"}
    assert live.http.get("/api/v1/users/me", headers=short).json()["name"] == "tester"
    time.sleep(2.5)
    refused(live, "POST", "/api/v1/runs", 401, f"token {expiring['id']} ", json=RUN, headers=short)
    resp = live.http.get("/api/v1/runs", headers=short)
    assert resp.status_code == 401 and "expired at" in resp.json()["detail"]
    assert resp.headers["WWW-Authenticate"] == "Bearer"

    second = live.http.post("/api/v1/tokens", json={"name": "laptop"}, headers=live.auth).json()
    laptop = {"Authorization": f"Bearer {second['token']}"}
    assert live.http.get("/api/v1/users/me", headers=laptop).status_code == 200
    refused(live, "DELETE", f"/api/v1/tokens/{second['id']}", 404, "of yours", headers=live.other)
    assert live.http.delete(f"/api/v1/tokens/{second['id']}", headers=live.auth).json()["revoked_at"] is not None
    revoked = live.http.post("/api/v1/runs", json=RUN, headers=laptop)
    assert revoked.status_code == 401 and "was revoked at" in revoked.json()["detail"]

    own = live.http.get("/api/v1/tokens", headers=live.auth).json()
    assert {t["user"] for t in own} == {"tester"} and "token" not in str([t["token"] for t in own if t["token"]])
    assert all(t["token"] is None for t in own)
    assert next(t for t in own if t["name"] == "tester")["last_used_at"] is not None
    everyone = live.http.get("/api/v1/tokens", headers=live.admin).json()
    assert {t["user"] for t in everyone} == {"tester", "admin", "other"}
    refused(live, "POST", "/api/v1/tokens", 403, "admin", json={"scopes": ["admin"]}, headers=live.auth)
    refused(live, "POST", "/api/v1/users", 403, "admin token", json={"name": "mallory"}, headers=live.auth)


def test_an_anonymous_runs_board_row_names_no_user_and_a_private_run_joins_when_published(live_pg: Live):
    live = live_pg
    meta = {
        "authors": "Ann Author, Bo Writer",
        "paper_url": "https://arxiv.org/abs/2403.19473",
        "code_url": "https://example.org/code",
    }
    anonymous = _submit(live, live.auth, method_name="blind method", visibility="anonymous", **meta)
    public = _submit(live, live.auth, method_name="open method", **meta)
    private = _submit(live, live.auth, method_name="held method", visibility="private")
    for run, ate in ((anonymous, 1.0), (public, 2.0), (private, 3.0)):
        finish_with_results(live.api, run["id"], {"ate_cm": ate, "acc_cm": 1.5})

    rows = {r["method_name"]: r for r in live.http.get("/api/v1/leaderboards/tiny").json()["rows"]}
    assert set(rows) == {"blind method", "open method"}
    assert rows["blind method"]["submitter"] is None and rows["blind method"]["method"]["authors"] == ""
    assert rows["open method"]["submitter"] == "tester"
    assert rows["open method"]["method"] == meta

    table = list(csv.DictReader(io.StringIO(live.http.get("/api/v1/leaderboards/tiny?format=csv").text)))
    by_method = {r["method"]: r for r in table}
    assert by_method["blind method"]["submitter"] == "" and by_method["blind method"]["authors"] == ""
    assert "tester" not in ",".join(by_method["blind method"].values())
    assert (by_method["open method"]["submitter"], by_method["open method"]["paper_url"]) == (
        "tester",
        meta["paper_url"],
    )
    latex = live.http.get("/api/v1/leaderboards/tiny?format=latex").text
    assert f"% run {public['id']} (open method): submitter: tester; authors: Ann Author" in latex
    assert f"% run {anonymous['id']} (blind method): paper_url:" in latex and latex.count("tester") == 1

    page = live.http.get("/scenarios/tiny").text
    blind_row = page[page.index(f'data-run="{anonymous["id"]}"') :]
    blind_row = blind_row[: blind_row.index("</tr>")]
    assert "blind method" in blind_row and "tester" not in blind_row and "Ann Author" not in blind_row
    open_row = page[page.index(f'data-run="{public["id"]}"') :]
    assert "submitted by tester" in open_row[: open_row.index("</tr>")]
    assert "held method" not in page
    # the run itself: anonymous to others, named to its owner
    assert live.http.get(f"/api/v1/runs/{anonymous['id']}", headers=live.other).json()["submitter"] is None
    assert live.http.get(f"/api/v1/runs/{anonymous['id']}", headers=live.auth).json()["submitter"] == "tester"

    assert live.http.post(f"/api/v1/runs/{private['id']}/publish", headers=live.auth).status_code == 200
    assert live.http.post(f"/api/v1/runs/{anonymous['id']}/publish", headers=live.auth).status_code == 200
    # all three public now, and one config of one submitter: one row of three runs, named by the latest
    (row,) = live.http.get("/api/v1/leaderboards/tiny").json()["rows"]
    assert row["n"] == 3 and row["run_ids"] == [anonymous["id"], public["id"], private["id"]]
    assert (row["method_name"], row["submitter"]) == ("held method", "tester")  # accepted: the name is out


def test_method_metadata_is_checked_and_a_bad_field_stores_nothing(live_pg: Live):
    live = live_pg
    for field, value, says in [
        ("paper_url", "javascript:alert(1)", "http://"),
        ("code_url", "ftp://example.org/x", "http://"),
        ("paper_url", "https://" + "a" * 600, "at most 500"),
        ("authors", "A" * 501, "at most 500"),
        ("authors", "Eve\u202eevil", "control"),
        ("visibility", "secret", "private"),
    ]:
        resp = refused(live, "POST", "/api/v1/runs", 422, says, json={**RUN, field: value}, headers=live.auth)
        assert resp.json()["detail"][0]["field"] == field
    refused(
        live,
        "POST",
        "/api/v1/external-runs",
        422,
        "paper_url",
        data={"method_name": "x", "scenario": "tiny", "paper_url": "data:text/html,hi"},
        files={"trajectory:plane-a": ("t.txt", b"0 0 0 0 0 0 0 1\n")},  # a multipart form, as the route takes
        headers=live.auth,
    )


def test_the_users_and_tokens_commands(pg_url, tmp_path, monkeypatch, capsys):
    """`nerfslam users create|list|limits` and `tokens create|list|revoke` on the service's database; the token
    they print works over HTTP until it is revoked."""
    import httpx

    from engine.cli import main
    from tests.support.service import make_settings

    settings = make_settings(tmp_path / "cli-data", database_url=pg_url)
    for key, value in {"DATA_DIR": settings.data_dir, "DATABASE_URL": pg_url, "TOKEN_SECRET": "test-secret"}.items():
        monkeypatch.setenv(f"NERFSLAM_{key}", str(value))

    def run(*argv: str) -> tuple[int, str]:
        code = main(list(argv))
        out = capsys.readouterr()
        return code, out.out + out.err

    assert run("users", "create", "alice", "--email", "alice@lab.org", "--max-active-runs", "3")[0] == 0
    code, text = run("users", "create", "alice")
    assert code == 2 and "exists already" in text
    code, text = run("tokens", "create", "--user", "alice", "--scope", "admin")
    assert code == 2 and "not an admin" in text
    code, text = run("tokens", "create", "--user", "alice", "--name", "laptop", "--expires-days", "30")
    assert code == 0 and "(submit, until" in text
    secret = text.strip().splitlines()[-1]
    assert secret.startswith("nsb_")
    database = f"database: {pg_url}"  # a write says which database it wrote (the test's URL has no password)
    assert run("users", "limits", "alice", "--max-active-runs", "-1", "--max-runs-per-day", "5")[1].splitlines() == [
        database,
        "user 'alice': max_active_runs=default, max_runs_per_day=5, max_writes_per_minute=default",
    ]
    code, text = run("users", "list")
    assert code == 0 and "alice  no  10/5/60  1  alice@lab.org" in text  # the settings' defaults fill the gaps
    code, text = run("tokens", "list")
    assert "1  alice  laptop  nsb_" in text and "submit" in text

    with serve(SimpleNamespace(app=create_app(settings))) as base, httpx.Client(base_url=base) as http:
        me = http.get("/api/v1/users/me", headers={"Authorization": f"Bearer {secret}"})
        assert me.status_code == 200 and me.json()["max_runs_per_day"] == 5
        assert run("tokens", "revoke", "1") == (0, f"{database}\ntoken 1 revoked\n")
        gone = http.get("/api/v1/users/me", headers={"Authorization": f"Bearer {secret}"})
        assert gone.status_code == 401 and "token 1 (nsb_" in gone.json()["detail"] and "revoked" in gone.text
    assert run("tokens", "revoke", "7")[0] == 2
