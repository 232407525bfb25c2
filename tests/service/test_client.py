"""`nerfslam submit` and `nerfslam results` against a real `nerfslam serve` (embedded: SQLite database and
broker, one worker) on the tiny dataset: a sweep queues one run per combination and follows them to the end,
a refused sweep submits nothing, and the downloads equal the API's files. The CLI runs in this process
(engine.cli.main), so its exit status and output are read directly; every request goes over real HTTP."""

from __future__ import annotations

import hashlib
import os
import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest

from engine.cli import main
from client.rest import EXIT_LIMITED, EXIT_SERVICE, EXIT_USAGE
from server.db import session_scope
from server.demo import wait_healthy
from server.embedded import open_services
from server.security import create_token, create_user
from server.settings import Settings
from tests.support.service import TINY_ENGINE, make_settings

# a few seconds per tiny sequence: 3 tracking steps instead of TINY_ENGINE's 30 (the last override wins)
FAST = [*TINY_ENGINE, "tracking.iters=3"]
GRID = ["field.type=dense,triplane", "renderer.type=sdf_direct,sdf_density"]
COMBOS = [
    ["field.type=dense", "renderer.type=sdf_direct"],
    ["field.type=dense", "renderer.type=sdf_density"],
    ["field.type=triplane", "renderer.type=sdf_direct"],
    ["field.type=triplane", "renderer.type=sdf_density"],
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Served:
    base: str
    token: str
    other_token: str
    limited_token: str  # of a user who may send one write a minute
    http: httpx.Client

    def runs(self) -> list[dict]:
        return self.http.get("/api/v1/runs", params={"limit": 500}).json()["items"]


@pytest.fixture(scope="module")
def served(tmp_path_factory, tiny_root) -> Iterator[Served]:
    """`nerfslam serve` in a child process, the tiny dataset registered, three submit tokens."""
    data_dir = tmp_path_factory.mktemp("client-service") / "data"
    settings: Settings = make_settings(data_dir, eval_samples=20_000)
    port = _free_port()
    env = {
        **os.environ,
        "NERFSLAM_DATA_DIR": str(data_dir),
        "NERFSLAM_TOKEN_SECRET": settings.token_secret,
        "NERFSLAM_SCENARIOS_FILE": str(settings.scenarios_file),
        "NERFSLAM_EVAL_SAMPLES": str(settings.eval_samples),
    }
    log = (data_dir / "serve.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "engine.cli", "serve", "--port", str(port), "--no-access-log"],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(base, proc, timeout_s=120)
        services = open_services(settings)
        with session_scope(services.factory) as s:
            token = create_token(s, services.secret_key, create_user(s, "client"))[1]
            other = create_token(s, services.secret_key, create_user(s, "other"))[1]
            limited = create_token(s, services.secret_key, create_user(s, "limited", max_writes_per_minute=1))[1]
            admin_user = create_user(s, "admin", is_admin=True)
            admin = create_token(s, services.secret_key, admin_user, scopes=["submit", "admin"])[1]
        with httpx.Client(base_url=base, timeout=60) as http:
            resp = http.post(
                "/api/v1/datasets",
                json={"name": "tiny", "root": str(tiny_root)},
                headers={"Authorization": f"Bearer {admin}"},
            )
            assert resp.status_code == 201, resp.text
            yield Served(base, token, other, limited, http)
    finally:
        proc.terminate()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def submit(served: Served, *args: str, token: str | None = None) -> list[str]:
    argv = ["submit", "--url", served.base, "--scenario", "tiny", "--preset", "quick", "--poll", "0.5", *args]
    return argv + ["--token", token or served.token]


@pytest.fixture(scope="module")
def sweep(served) -> dict:
    """A 2 x 2 sweep (F x G), submitted and followed to the end by the CLI: its exit status, output and the
    ids it printed."""
    import contextlib
    import io

    out, err = io.StringIO(), io.StringIO()
    sets = [f"--set={o}" for o in FAST]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(submit(served, "--name", "sweep", *sets, "--grid", *GRID))
    ids = [int(i) for i in re.findall(r"^submitted run (\d+):", out.getvalue(), re.M)]
    return {"code": code, "out": out.getvalue(), "err": err.getvalue(), "ids": ids}


@pytest.mark.slow
def test_a_grid_sweep_queues_one_run_per_combination_and_follows_them(served, sweep):
    assert sweep["code"] == 0, sweep["err"]
    assert len(sweep["ids"]) == 4
    runs = {r["id"]: r for r in served.runs()}
    for run_id, combo in zip(sweep["ids"], COMBOS):
        run = runs[run_id]
        assert run["status"] == "succeeded"
        assert run["overrides"] == [*FAST, *combo]  # the grid's values after --set's
        assert run["method_name"] == f"sweep ({', '.join(combo)})"
        assert all(q["status"] == "succeeded" for q in run["sequences"])
    # the progress bars reached the end, counting whole sequences: one "2/2 sequences" per run
    assert sweep["err"].count("2/2 sequences") >= 4 and "0.5" not in re.findall(r"[\d.]+/2 sequences", sweep["err"])
    # every run's row of its track's board, with the board's own numbers: the cut-down protocol is not the quick
    # track's, so the rows are unofficial and say why
    board = served.http.get("/api/v1/leaderboards/tiny?unofficial=true").json()
    printed = sweep["out"].split("board of tiny (quick track):\n", 1)[1].splitlines()
    assert len(printed) == 1 + 4  # the header and one row per run
    assert board["rows"] == [] and {r["run_id"] for r in board["unofficial"]} == set(sweep["ids"])
    for row in board["unofficial"]:
        line = next(line for line in printed if line.startswith(f"#{row['run_id']} "))
        assert row["method_name"] in line and "[unofficial, not ranked: changes " in line
        assert "tracking.iters" in line and "tracking.iters" in row["protocol_changes"]
        ate = row["cells"]["ate_cm"]["value"]
        assert f"{ate:.2f}" in line
    # and at submission, on stderr: each run says it will not be ranked, and why
    assert sweep["err"].count("unofficial on the quick track, never ranked: it changes ") == 4


@pytest.mark.slow
def test_results_downloads_the_files_the_api_serves(served, sweep, tmp_path, capsys):
    run_id = sweep["ids"][0]
    code = main(["results", str(run_id), "--url", served.base, "--token", served.token, "--out", str(tmp_path)])
    assert code == 0, capsys.readouterr().err
    results = served.http.get(f"/api/v1/runs/{run_id}/results").json()
    auth = {"Authorization": f"Bearer {served.token}"}
    from engine.artifacts import ARTIFACTS

    seen = 0
    for seq in results:
        for art in seq["artifacts"]:
            body = served.http.get(art["url"], headers=auth).content
            local = (tmp_path / seq["sequence"] / ARTIFACTS[art["kind"]].filename).read_bytes()
            assert local == body, art["kind"]
            if art["kind"] != "log":
                assert hashlib.sha256(local).hexdigest() == art["sha256"]
            seen += 1
    assert seen >= 2 * 8  # mesh, trajectories, metrics, curves, config, log, plot per sequence
    assert f"{seen} files of run {run_id}" in capsys.readouterr().out
    assert not list(tmp_path.rglob("*.part"))

    # without a token, or with another user's, each log is skipped with a warning (401, 403) and the rest is read
    for name, token in (("anon", []), ("other", ["--token", served.other_token])):
        folder = tmp_path / name
        assert main(["results", str(run_id), "--url", served.base, *token, "--out", str(folder)]) == 0
        out = capsys.readouterr()
        assert out.err.count("warning: skipped") == len(results), out.err
        assert ("401" if name == "anon" else "403") in out.err
        assert f"{seen - len(results)} files of run {run_id}" in out.out
        assert not list(folder.rglob("log.txt*")) and (folder / "plane-a" / "mesh.ply").exists()


def test_a_bad_grid_key_exits_2_naming_it_and_submits_nothing(served, capsys):
    before = len(served.runs())
    code = main(submit(served, "--name", "bad", "--grid", "field.type=dense,triplane", "field.typo=1,2"))
    err = capsys.readouterr().err
    assert code == EXIT_USAGE
    assert "4 of 4 runs do not validate; nothing was submitted" in err
    assert "config.field.typo" in err and "(from --grid field.typo=...)" in err
    assert len(served.runs()) == before


@pytest.mark.parametrize(
    ("grid", "message"),
    [
        (["field.type"], "--grid 'field.type' must look like key.path=value1,value2"),
        (["field.type=dense,"], "must look like key.path=value1,value2"),
        (["field.type=dense,dense"], "lists a value twice"),
        (["field.type=dense", "field.type=hash"], "names 'field.type' twice"),
    ],
)
def test_a_malformed_grid_is_a_usage_error(served, capsys, grid, message):
    before = len(served.runs())
    assert main(submit(served, "--name", "m", "--grid", *grid)) == EXIT_USAGE
    assert message in capsys.readouterr().err
    assert len(served.runs()) == before


def test_no_follow_returns_once_queued(served, capsys):
    code = main(
        submit(served, "--name", "queued", "--sequences", "plane-a", "--no-follow", *[f"--set={o}" for o in FAST])
    )
    out = capsys.readouterr().out
    assert code == 0
    run_id = int(re.search(r"^submitted run (\d+):", out, re.M).group(1))
    assert f"{served.base}/api/v1/runs/{run_id}" in out
    run = served.http.get(f"/api/v1/runs/{run_id}").json()
    assert run["status"] in ("queued", "running") and run["sequences"][0]["sequence"] == "plane-a"
    served.http.post(f"/api/v1/runs/{run_id}/cancel", headers={"Authorization": f"Bearer {served.token}"})


def test_refusals_name_the_flag_and_the_fix(served, capsys, monkeypatch):
    before = len(served.runs())
    cases = [
        (["--url", "ftp://127.0.0.1"], EXIT_USAGE, "is not an http(s) URL with a host"),
        (["--url", f"http://127.0.0.1:{_free_port()}"], EXIT_SERVICE, "connection refused"),
        (["--url", f"{served.base}/scenarios"], EXIT_SERVICE, "is --url (or NERFSLAM_URL) a nerfslam service?"),
        (["--token", "nsb_not-a-token"], EXIT_SERVICE, "refused the token (401"),
        (["--scenario", "nowhere"], EXIT_USAGE, "refused (404: unknown scenario 'nowhere'"),
        (["--set", "tracking.iters=many"], EXIT_USAGE, "config.tracking.iters"),
    ]
    for extra, code, message in cases:
        argv = submit(served, "--name", "m") + extra  # a later flag wins over submit()'s
        assert main(argv) == code, (extra, capsys.readouterr().err)
        err = capsys.readouterr().err
        assert message in err, (extra, err)
        assert "Traceback" not in err
    monkeypatch.delenv("NERFSLAM_TOKEN", raising=False)
    argv = ["submit", "--url", served.base, "--name", "m", "--scenario", "tiny"]
    assert main(argv) == EXIT_USAGE
    assert "pass --token or set NERFSLAM_TOKEN" in capsys.readouterr().err
    assert len(served.runs()) == before
    # the environment gives the URL and the token when the flags do not
    monkeypatch.setenv("NERFSLAM_URL", served.base + "/api/v1/")
    monkeypatch.setenv("NERFSLAM_TOKEN", served.token)
    assert main(["submit", "--name", "m", "--scenario", "tiny", "--set", "tracking.iters=many"]) == EXIT_USAGE
    assert "config.tracking.iters" in capsys.readouterr().err


def test_a_sweep_over_the_write_rate_exits_4_with_the_services_limit_and_stores_no_more(served, capsys):
    """The limited user may send one write a minute: the sweep's first run is queued, the second gets the
    service's 429, whose Retry-After (up to a minute) is beyond --max-wait, so the client stops there."""
    grid = ["--grid", "field.type=dense,triplane"]
    argv = submit(served, "--name", "limited", "--no-follow", "--max-wait", "1", *grid, token=served.limited_token)
    assert main([*argv, *(f"--set={o}" for o in FAST)]) == EXIT_LIMITED
    err = capsys.readouterr().err
    assert "over a limit of the service (429: rate limit: user 'limited' may send 1 write requests a minute" in err
    assert "max_writes_per_minute" in err and "or raise --max-wait" in err
    assert [r["method_name"] for r in served.runs() if r["method_name"].startswith("limited")] == [
        "limited (field.type=dense)"
    ]
