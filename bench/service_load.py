"""Load on the REST API: a database seeded with N finished runs, C concurrent clients on 127.0.0.1.

    python bench/service_load.py [--runs 10000] [--clients 8] [--requests 400] [--max-seconds 120]

Prints p50/p95 latency of GET /leaderboards/demo-lab (JSON) and of POST /runs (a quick submission; no worker
runs, so they stay queued), plus the time of one cold (uncached) leaderboard build over every seeded run.
Uses a fresh embedded data directory (SQLite database and broker) unless NERFSLAM_DATABASE_URL is set.
"""

from __future__ import annotations

import argparse
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
from sqlalchemy import insert, select

from engine.results import SequenceSummary
from server import models
from server.db import make_engine, session_scope, upgrade_database, utcnow
from server.embedded import worker_env
from server.scenarios import load_manifest
from server.settings import Settings


def seed(settings: Settings, runs: int) -> str:
    """`runs` succeeded runs on demo-lab with results on both sequences; returns a token."""
    from server.services import build_services
    from server.security import create_token, create_user

    services = build_services(settings)
    with session_scope(services.factory) as s:
        # the bench's clients submit far past the default per-user limits, which are not what it measures
        bench = create_user(s, "bench", max_active_runs=0, max_runs_per_day=0, max_writes_per_minute=0)
        _, token = create_token(s, services.secret_key, bench)
        scenario = s.scalar(select(models.Scenario).where(models.Scenario.slug == "demo-lab"))
        assert scenario is not None, "build_services syncs the scenario manifest, which holds demo-lab"
        seq_ids = {q.id: q.slug for q in scenario.sequences}
        token_id = s.scalar(select(models.ApiToken.id))
    demo = load_manifest(settings.scenarios_file).get("demo-lab")
    assert demo is not None
    lab_keys = [column.metric.key for column in demo.columns]  # the board's own columns
    rng = random.Random(0)
    engine = make_engine(settings.resolved_database_url)
    now = utcnow()
    with engine.begin() as conn:
        for start in range(0, runs, 1000):
            n = min(1000, runs - start)
            ids = range(start + 1, start + n + 1)
            conn.execute(
                insert(models.Submission),
                [
                    dict(
                        id=i,
                        scenario_id=scenario.id,
                        token_id=token_id,
                        kind="engine",
                        method_name=f"method {i}",
                        description="",
                        preset="quick",
                        overrides=[],
                        config={"field": {"type": "dense"}, "renderer": {"type": "sdf_direct"}},
                        sequence_slugs=[q.slug for q in scenario.sequences],
                        request_sha256="0" * 64,
                        created_at=now,
                    )
                    for i in ids
                ],
            )
            conn.execute(
                insert(models.Run),
                [
                    dict(
                        id=i,
                        submission_id=i,
                        number=1,
                        is_current=True,
                        status="succeeded",
                        cancel_requested=False,
                        claim_count=1,
                        queued_at=now,
                        finished_at=now,
                    )
                    for i in ids
                ],
            )
            conn.execute(
                insert(models.SequenceResult),
                [
                    dict(
                        run_id=i,
                        sequence_id=q,
                        status="succeeded",
                        created_at=now,
                        metrics=SequenceSummary.model_validate(
                            {
                                "sequence": seq_ids[q],
                                "status": "succeeded",
                                **{k: rng.uniform(1, 100) for k in lab_keys},
                            }
                        ),
                    )
                    for i in ids
                    for q in seq_ids
                ],
            )
    engine.dispose()
    return token


def percentile(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100)[int(q) - 1] if len(values) > 1 else values[0]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--requests", type=int, default=400, help="total requests of each kind")
    parser.add_argument("--max-seconds", type=float, default=120)
    args = parser.parse_args()

    data_dir = Path(tempfile.mkdtemp(prefix="nerfslam-load-"))
    settings = Settings(data_dir=data_dir, token_secret="bench")
    upgrade_database(settings.resolved_database_url)
    t0 = time.perf_counter()
    token = seed(settings, args.runs)
    print(f"seeded {args.runs} runs in {time.perf_counter() - t0:.1f} s ({settings.resolved_database_url})")

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = subprocess.Popen(
        [sys.executable, "-m", "engine.cli", "serve", "--no-worker", "--port", str(port)],
        env=worker_env(settings),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}/api/v1"
    try:
        from server.demo import wait_healthy

        wait_healthy(base.removesuffix("/api/v1"), server)
        t0 = time.perf_counter()
        rows = len(httpx.get(f"{base}/leaderboards/demo-lab", timeout=300).json()["rows"])
        print(f"cold leaderboard build over {rows} runs: {(time.perf_counter() - t0) * 1000:.0f} ms")
        latencies: dict[str, list[float]] = {"leaderboard": [], "submit": []}
        budget = {"leaderboard": args.requests, "submit": args.requests}
        lock, deadline = threading.Lock(), time.monotonic() + args.max_seconds

        def client(kind: str) -> None:
            with httpx.Client(timeout=60) as http:
                while time.monotonic() < deadline:
                    with lock:
                        if budget[kind] == 0:
                            return
                        budget[kind] -= 1
                    t = time.perf_counter()
                    if kind == "leaderboard":
                        resp = http.get(f"{base}/leaderboards/demo-lab")
                    else:
                        resp = http.post(
                            f"{base}/runs",
                            headers={"Authorization": f"Bearer {token}"},
                            json={"method_name": "load", "scenario": "demo-lab", "preset": "quick"},
                        )
                    resp.raise_for_status()
                    with lock:
                        latencies[kind].append((time.perf_counter() - t) * 1000)

        threads = [
            threading.Thread(target=client, args=(kind,))
            for kind in latencies
            for _ in range(max(1, args.clients // 2))
        ]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        print(f"{args.clients} concurrent clients, {wall:.1f} s:")
        for kind, values in latencies.items():
            print(
                f"  {kind:<12} n={len(values):<5} p50 {percentile(values, 50):8.1f} ms   "
                f"p95 {percentile(values, 95):8.1f} ms"
            )
    finally:
        server.terminate()
        server.wait(30)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    sys.exit(main())
