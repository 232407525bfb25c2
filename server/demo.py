"""`nerfslam demo`: the embedded service end to end, driven through its own REST API.

Starts `nerfslam serve` on 127.0.0.1 (SQLite database and broker under the work dir; one worker per core, at
most one per sequence of the scenario, so its sequences run side by side; their output goes to worker.log
there, so the terminal shows the demo's own lines), creates a token, submits a `quick` run on the demo scenario,
shows its progress, waits for it, prints the leaderboard, the page URLs and the token with the line that puts
it in a shell for `nerfslam submit`, then keeps serving until Ctrl-C (or stops at once with --exit). With
--plugins it also submits one run per installed F or G plugin (the examples of docs/extending.md, once pip
installed), each beside the built-in partner of the demo's own run, so their rows join the demo board.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import httpx

from engine.errors import UserError
from server.lifecycle import TERMINAL, RunStatus, SequenceActivity
from server.settings import Settings


# README.md, "Against the demo", shows the same command; tests/service/test_demo_flow.py runs it
SUBMIT_EXAMPLE = "nerfslam submit --name sweep --scenario {scenario} --preset quick --grid field.type=dense,triplane"


def wait_healthy(base: str, proc: subprocess.Popen, timeout_s: float = 180.0) -> None:
    """Block until GET /api/v1/health answers 200, or fail if the server process exits or times out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise UserError(f"the service exited with code {proc.returncode} before it answered; see its output above")
        try:
            if httpx.get(f"{base}/api/v1/health", timeout=2).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.5)
    raise UserError(f"the service did not answer on {base} within {timeout_s:.0f} s")


def demo_workers(settings: Settings, scenario: str) -> int:
    """One embedded worker per core, but no more than the scenario has sequences (at least one)."""
    from engine.process import default_threads
    from server.scenarios import load_manifest

    spec = load_manifest(settings.scenarios_file).get(scenario)
    return max(1, min(default_threads(), len(spec.sequences) if spec is not None else 1))


DEMO_METHOD = "Dense grid, SDF(direct), quick"


def demo_submissions(scenario: str, overrides: list[str], plugins: bool) -> list[dict]:
    """The demo's own run, then with `plugins` one per installed plugin: an F plugin with SDF(direct) and a G
    plugin with the Dense grid, the demo run's partners, on the same preset and overrides."""
    from engine.plugins import external

    def body(name: str, extra: list[str]) -> dict:
        return {
            "method_name": name,
            "scenario": scenario,
            "preset": "quick",
            "overrides": [*overrides, *extra],
            "description": "submitted by `nerfslam demo`",
        }

    bodies = [body(DEMO_METHOD, [])]
    for plugin in external() if plugins else []:
        partner = "SDF(direct)" if plugin.group == "field" else "Dense grid"
        name = f"{plugin.plugin.label} ({plugin.distribution} {plugin.version}), {partner}, quick"
        bodies.append(body(name, [f"{plugin.group}.type={plugin.type}"]))
    return bodies


def _progress_line(run: dict) -> str:
    return f"run {run['id']} {run['status']}: " + ", ".join(
        f"{q['sequence']} {q['status']}"
        + (f" {q['frames_done']}/{q['total']}" if q["status"] == SequenceActivity.RUNNING else "")
        for q in run["sequences"]
    )


def run_demo(
    workdir: Path,
    port: int,
    scenario: str,
    overrides: list[str],
    exit_after: bool,
    workers: int | None = None,
    plugins: bool = False,
) -> int:
    from server.db import session_scope
    from server.embedded import exit_on_sigterm, open_services
    from server.security import create_token, ensure_user

    exit_on_sigterm()
    workdir = workdir.resolve()
    settings = Settings(data_dir=workdir, public_url=f"http://127.0.0.1:{port}")
    services = open_services(settings)  # migrates the database before the server starts
    with session_scope(services.factory) as s:
        _, token = create_token(s, services.secret_key, ensure_user(s, "demo"), "nerfslam demo")
    base = settings.public_url
    env_line = f"export NERFSLAM_URL={base} NERFSLAM_TOKEN={token}"
    print(f"starting the service on {base} (data under {workdir})", flush=True)
    # no access log: the demo polls the run every 2 s, and a line per request would bury its progress lines
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "engine.cli",
            "serve",
            "--data-dir",
            str(workdir),
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-access-log",
            "--worker-log",
            str(workdir / "worker.log"),
            "--workers",
            str(workers or demo_workers(settings, scenario)),
        ]
    )
    try:
        wait_healthy(base, proc)
        headers = {"Authorization": f"Bearer {token}"}
        runs = []
        for i, body in enumerate(demo_submissions(scenario, overrides, plugins)):
            resp = httpx.post(f"{base}/api/v1/runs", json=body, headers=headers, timeout=60)
            if resp.status_code not in (200, 202):
                if i == 0:
                    raise UserError(f"submission refused ({resp.status_code}): {resp.text}")
                print(f"{body['method_name']}: refused ({resp.status_code}): {resp.text}", flush=True)
                continue
            runs.append(resp.json())
            print(f"submitted run {runs[-1]['id']}: {body['method_name']}", flush=True)
        run = runs[0]
        print(
            f"{len(runs)} run(s) on {scenario} ({len(run['sequences'])} synthetic sequences, generated on first use; "
            "the quick preset takes a few minutes per sequence on a laptop CPU)",
            flush=True,
        )
        shown: dict[int, str] = {}
        while any(r["status"] not in TERMINAL for r in runs):
            time.sleep(2)
            runs = [httpx.get(f"{base}/api/v1/runs/{r['id']}", timeout=30).json() for r in runs]
            for r in runs:
                line = _progress_line(r)
                if line != shown.get(r["id"]):
                    print(line, flush=True)
                    shown[r["id"]] = line
        run = runs[0]
        for r in runs:
            if r["status"] != RunStatus.SUCCEEDED:
                print(f"run {r['id']} ended {r['status']}: {r['failure_reason']}", flush=True)
        board = httpx.get(f"{base}/api/v1/leaderboards/{scenario}", timeout=60).json()
        from client.rest import format_board

        print(f"\nleaderboard of {scenario}:\n{format_board(board)}\n")
        print(f"leaderboard page: {base}/scenarios/{scenario}")
        print(f"run page:         {base}/runs/{run['id']}")
        print(f"REST API:         {base}/api/v1/docs")
        print(f"worker log:       {workdir / 'worker.log'}\n")
        print(f"a token of user demo for this service (scope submit; shown only now), for your shell:\n\n{env_line}\n")
        print(f"then, for example:\n\n  {SUBMIT_EXAMPLE.format(scenario=scenario)}\n", flush=True)
        if not exit_after:
            print("serving until Ctrl-C", flush=True)
            proc.wait()
        return 0 if all(r["status"] == RunStatus.SUCCEEDED for r in runs) else 1
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
