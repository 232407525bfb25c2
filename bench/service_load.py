"""Load on the REST API: a database seeded with N finished runs, C concurrent clients on 127.0.0.1.

    python bench/service_load.py [--runs 10000] [--clients 8] [--requests 400] [--max-seconds 120]
                                 [--postgresql postgresql://root@127.0.0.1:5432/test [--broker redis://127.0.0.1:6379/5]]

Prints the time of the cold (uncached) board: the first GET /leaderboards/demo-lab over every seeded run (one
in twenty has a failed sequence); warm p50/p95 of that JSON (its first page) and of POST /runs (a quick
submission; no worker runs, so they stay queued) with C clients at once, half of each, each client a process;
warm p50/p95 of the JSON and of the board page with one client alone; and the rebuild after a run finishes and
after a rerun (each must change the board's total).
Uses a fresh embedded data directory (SQLite database and broker), or with --postgresql a scratch database
created on that server and dropped afterwards, with the embedded broker or the one --broker names (a deployment
on PostgreSQL has Redis beside it: docs/deploy.md). After seeding, the database's planner statistics are
gathered (ANALYZE), as a database that has been in use has them.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import random
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
from sqlalchemy import create_engine, func, insert, select, text

from engine.results import SequenceSummary
from server import models
from server.db import make_engine, normalize_url, session_scope, upgrade_database, utcnow
from server.embedded import worker_env
from server.scenarios import load_manifest
from server.settings import Settings


SUBMISSION = {"method_name": "load", "scenario": "demo-lab", "preset": "quick"}
FAILED_EVERY = 20  # one seeded run in this many failed its last sequence (partial: on the board, after the rest)


def seed(settings: Settings, runs: int) -> str:
    """`runs` finished runs on demo-lab with results on both sequences (every FAILED_EVERY-th partial, its last
    sequence failed); returns a token."""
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
    # no connection of this process may stay open on an SQLite file while make_engine opens another: closing
    # any descriptor of the file drops the process's locks on it (POSIX), and later reads see a stale WAL
    services.factory.kw["bind"].dispose()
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
                        track="quick",
                        protocol_changes=[],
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
                        status="partial" if i % FAILED_EVERY == 0 else "succeeded",
                        cancel_requested=False,
                        claim_count=1,
                        queued_at=now,
                        finished_at=now,
                    )
                    for i in ids
                ],
            )
            last = max(seq_ids)
            conn.execute(
                insert(models.SequenceResult),
                [
                    result(i, q, seq_ids[q], lab_keys, rng, failed=i % FAILED_EVERY == 0 and q == last)
                    for i in ids
                    for q in seq_ids
                ],
            )
        if engine.dialect.name == "postgresql":  # the rows above name their ids: move the id sequences past them
            for table in ("submission", "run", "sequence_result"):
                conn.execute(
                    text(f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), (SELECT max(id) FROM {table}))")
                )
    # a bulk load leaves the planner without statistics (autovacuum gathers them later on a server in use):
    # without them PostgreSQL plans the board's joins for a handful of rows
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("ANALYZE"))
    engine.dispose()
    return token


def result(run_id: int, sequence_id: int, slug: str, keys: list[str], rng: random.Random, failed: bool = False) -> dict:
    """A sequence_result row as the worker stores it: numbers on the board's metrics, or a failure."""
    status = "failed" if failed else "succeeded"
    numbers = {} if failed else {k: rng.uniform(1, 100) for k in keys}
    summary = SequenceSummary.model_validate({"sequence": slug, "status": status, **numbers})
    return dict(
        run_id=run_id,
        sequence_id=sequence_id,
        status=status,
        error="RuntimeError: seeded failure" if failed else None,
        created_at=utcnow(),
        metrics=summary,
        **models.result_scores(summary),  # what the ORM copies out of the summary on every write
    )


def finish_one(settings: Settings, token: str) -> None:
    """One more run finishes, as a worker finishes it: its results, then its status (a new row on the board)."""
    engine = make_engine(settings.resolved_database_url)
    with engine.begin() as conn:
        run_id = conn.scalar(select(func.max(models.Run.id)).where(models.Run.status == "queued"))
        scenario = conn.execute(
            select(models.Submission.scenario_id).join(models.Run).where(models.Run.id == run_id)
        ).scalar_one()
        sequences = conn.execute(
            select(models.Sequence.id, models.Sequence.slug).where(models.Sequence.scenario_id == scenario)
        ).all()
        keys = [c.metric.key for c in load_manifest(settings.scenarios_file).get("demo-lab").columns]  # type: ignore[union-attr]
        rng = random.Random(run_id)
        conn.execute(insert(models.SequenceResult), [result(run_id, q, slug, keys, rng) for q, slug in sequences])
        conn.execute(
            models.Run.__table__.update()
            .where(models.Run.id == run_id)
            .values(status="succeeded", finished_at=utcnow())
        )
    engine.dispose()


@contextmanager
def scratch_postgresql(server_url: str) -> Iterator[str]:
    """A fresh database on the PostgreSQL server of `server_url`, dropped afterwards."""
    name = f"nerfslam_load_{uuid.uuid4().hex[:8]}"
    admin = create_engine(normalize_url(server_url), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield server_url.rsplit("/", 1)[0] + f"/{name}"
    finally:
        with admin.connect() as conn:
            conn.execute(text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"), {"n": name})
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


def percentile(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100)[int(q) - 1] if len(values) > 1 else values[0]


def timed(get) -> tuple[float, httpx.Response]:
    t = time.perf_counter()
    resp = get()
    resp.raise_for_status()
    return (time.perf_counter() - t) * 1000, resp


def client(kind: str, requests: int, deadline: float, base: str, auth: dict[str, str]) -> list[float]:
    """One client's latencies [ms]: `requests` board JSON pages or quick submissions, one after another."""
    found = []
    with httpx.Client(timeout=60) as http:
        for _ in range(requests):
            if time.monotonic() >= deadline:
                break
            if kind == "board JSON":
                ms, _ = timed(lambda: http.get(f"{base}/leaderboards/demo-lab"))
            else:
                ms, _ = timed(lambda: http.post(f"{base}/runs", headers=auth, json=SUBMISSION))
            found.append(ms)
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--requests", type=int, default=400, help="total requests of each kind")
    parser.add_argument("--max-seconds", type=float, default=120)
    parser.add_argument("--postgresql", metavar="URL", help="a database URL on the PostgreSQL server to load")
    parser.add_argument("--broker", metavar="URL", default="", help="the Celery broker (default: the embedded one)")
    args = parser.parse_args()
    if args.postgresql:
        with scratch_postgresql(args.postgresql) as url:
            return load(args, url)
    return load(args, "")


def load(args: argparse.Namespace, database_url: str) -> int:
    data_dir = Path(tempfile.mkdtemp(prefix="nerfslam-load-"))
    settings = Settings(data_dir=data_dir, token_secret="bench", database_url=database_url, broker_url=args.broker)
    upgrade_database(settings.resolved_database_url)
    t0 = time.perf_counter()
    token = seed(settings, args.runs)
    print(
        f"seeded {args.runs} runs in {time.perf_counter() - t0:.1f} s ({settings.resolved_database_url.split(':')[0]})"
    )

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    server = subprocess.Popen(
        [sys.executable, "-m", "engine.cli", "serve", "--no-worker", "--port", str(port)],
        env=worker_env(settings),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    site = f"http://127.0.0.1:{port}"
    base = f"{site}/api/v1"
    board_url = f"{base}/leaderboards/demo-lab"
    auth = {"Authorization": f"Bearer {token}"}
    try:
        from server.demo import wait_healthy

        wait_healthy(site, server)
        cold, resp = timed(lambda: httpx.get(board_url, timeout=300))
        total = resp.json()["total"]
        print(f"cold board build over {total} runs (first GET, JSON page 1): {cold:.0f} ms")
        # each client is a process of its own, as the users of a service are: threads of one Python process
        # would also measure how long each waits for that process's GIL behind the others
        kinds = ("board JSON", "submit")
        per_kind = max(1, args.clients // 2)
        deadline = time.monotonic() + args.max_seconds  # CLOCK_MONOTONIC: one clock for every process
        jobs = [
            (kind, args.requests // per_kind + (i < args.requests % per_kind), deadline, base, auth)
            for kind in kinds
            for i in range(per_kind)
        ]
        t0 = time.perf_counter()
        with multiprocessing.get_context("fork").Pool(len(jobs)) as pool:
            done = pool.starmap(client, jobs)
        wall = time.perf_counter() - t0
        latencies = {kind: [ms for (k, *_), found in zip(jobs, done) if k == kind for ms in found] for kind in kinds}
        print(
            f"warm, {args.clients} concurrent clients (half board JSON, half submissions) for {wall:.1f} s, then alone:"
        )
        alone = {}  # one client at a time, nothing else asked of the server: the boards' own cost
        with httpx.Client(timeout=60) as http:
            alone["board JSON"] = [timed(lambda: http.get(board_url))[0] for _ in range(100)]
            alone["board page"] = [timed(lambda: http.get(f"{site}/scenarios/demo-lab"))[0] for _ in range(40)]
        for title, kind, values in [
            *((f"{args.clients} clients", k, v) for k, v in latencies.items()),
            *(("one client", k, v) for k, v in alone.items()),
        ]:
            print(
                f"  {title:<11} {kind:<11} n={len(values):<5} p50 {percentile(values, 50):8.1f} ms   "
                f"p95 {percentile(values, 95):8.1f} ms"
            )
        finish_one(settings, token)
        ms, resp = timed(lambda: httpx.get(board_url, timeout=300))
        assert resp.json()["total"] == total + 1, "a finished run must enter the board"
        print(f"rebuild after a run finished: {ms:.0f} ms ({total + 1} runs)")
        rerun = httpx.post(f"{base}/runs/1/rerun", headers=auth, timeout=60)
        rerun.raise_for_status()
        ms, resp = timed(lambda: httpx.get(board_url, timeout=300))
        assert resp.json()["total"] == total, "a rerun's old run must leave the board"
        print(f"rebuild after a rerun: {ms:.0f} ms ({total} runs)")
    finally:
        server.terminate()
        server.wait(30)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    sys.exit(main())
