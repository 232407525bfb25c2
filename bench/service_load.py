"""Load on the REST API: a database seeded with N finished runs, C concurrent clients on 127.0.0.1.

    python bench/service_load.py [--runs 10000] [--clients 8] [--requests N] [--max-seconds 60]
                                 [--api-processes 1]
                                 [--postgresql postgresql://root@127.0.0.1:5432/test [--broker redis://127.0.0.1:6379/5]]
                                 [--keep]

Seeds in bulk (COPY on PostgreSQL, executemany on SQLite; one in twenty runs has a failed sequence) and rebuilds
the boards from the rows (server.boards.state.rebuild_boards, as migration 0011 does), timing both. Prints the
cold board (each API process's first GET of /leaderboards/demo-lab, which reads the kept rows, then the board
page, then its first submission); warm p50/p95 of the board JSON (its first page), the board page (/scenarios/demo-lab, figures included)
and POST /runs (a quick submission; no worker runs, so they stay queued) with C clients at once, each client a
process (half read, half submit) asking one request after another until --max-seconds (or --requests of each
kind are done), while a run finishes every second beside them, with the time from each such
commit until every API process's board lists it; the same reads with one client alone; and the board after a
run finishes and after a rerun (each must change the board's total).
Uses a fresh embedded data directory (SQLite database and broker), or with --postgresql a scratch database
created on that server and dropped afterwards, with the embedded broker or the one --broker names (a deployment
on PostgreSQL has Redis beside it: docs/deploy.md). With --keep, the PostgreSQL database is named after --runs and
kept, and a later run with --keep puts it back to its seeded runs instead of seeding again (a million runs take
about 15 minutes to seed). After seeding, the database's planner statistics are
gathered (ANALYZE), as a database that has been in use has them.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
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
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
from sqlalchemy import create_engine, func, select, text

from engine.metrics.catalog import METRICS
from engine.results import SequenceSummary
from server import models
from server.boards.state import keep_boards
from server.db import make_engine, make_session_factory, normalize_url, session_scope, upgrade_database, utcnow
from server.embedded import worker_env
from server.scenarios import load_manifest
from server.settings import Settings


SUBMISSION = {"method_name": "load", "scenario": "demo-lab", "preset": "quick"}
PROVENANCE = {"engine_version": "0.1.0", "git_commit": "bench", "python": "3.11", "torch": "2.13.0", "open3d": "0.19",
              "numpy": "2.2", "device": "cpu", "cpu_model": "", "threads": 2, "host": "bench"}  # fmt: skip
FAILED_EVERY = 20  # one seeded run in this many failed its last sequence (partial: on the board, after the rest)


def seed(settings: Settings, runs: int) -> str:
    """`runs` finished runs on demo-lab with results on both sequences (every FAILED_EVERY-th partial, its last
    sequence failed), written in bulk (COPY on PostgreSQL, executemany on SQLite), then the boards rebuilt from
    them (server.boards.state.rebuild_boards, as migration 0011 fills them); returns a token."""
    from server.boards.state import rebuild_boards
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
        scenario_id = scenario.id
        token_id = s.scalar(select(models.ApiToken.id))
    # no connection of this process may stay open on an SQLite file while make_engine opens another: closing
    # any descriptor of the file drops the process's locks on it (POSIX), and later reads see a stale WAL
    services.factory.kw["bind"].dispose()
    demo = load_manifest(settings.scenarios_file).get("demo-lab")
    assert demo is not None
    lab_keys = [column.metric.key for column in demo.columns]  # the board's own columns
    rng = random.Random(0)
    engine = make_engine(settings.resolved_database_url)
    now = utcnow().isoformat(sep=" ")
    slugs = json.dumps(list(seq_ids.values()))
    config = json.dumps({"field": {"type": "dense"}, "renderer": {"type": "sdf_direct"}})
    metric_columns = list(METRICS)
    tables = {
        "submission": (
            "id", "scenario_id", "token_id", "kind", "method_name", "description", "preset", "track",
            "protocol_changes", "overrides", "config", "sequence_slugs", "request_sha256", "visibility", "authors",
            "created_at",
        ),
        "run": ("id", "submission_id", "number", "is_current", "status", "cancel_requested", "claim_count",
                "queued_at", "finished_at"),
        "sequence_result": ("id", "run_id", "sequence_id", "status", "error", "metrics", *metric_columns, "created_at"),
    }  # fmt: skip
    last = max(seq_ids)
    postgresql = engine.dialect.name == "postgresql"
    raw = engine.raw_connection()
    try:
        cursor = raw.cursor()
        if postgresql:  # the board triggers note every row; the rebuild below reads them all anyway
            cursor.execute("SET session_replication_role = replica")
        result_id = 0
        for start in range(0, runs, CHUNK):
            ids = range(start + 1, min(runs, start + CHUNK) + 1)
            rows: dict[str, list[tuple]] = {name: [] for name in tables}
            for i in ids:
                partial = i % FAILED_EVERY == 0
                rows["submission"].append(
                    (i, scenario_id, token_id, "engine", f"method {i}", "", "quick", "quick", "[]", "[]", config,
                     slugs, "0" * 64, "public", "", now)
                )  # fmt: skip
                status = "partial" if partial else "succeeded"
                rows["run"].append((i, i, 1, True, status, False, 1, now, now))
                for q, slug in seq_ids.items():
                    result_id += 1
                    rows["sequence_result"].append(
                        (result_id, i, q, *result(slug, lab_keys, rng, partial and q == last), now)
                    )
            for name, columns in tables.items():
                _bulk(cursor, postgresql, name, columns, rows[name])
        if postgresql:
            cursor.execute("SET session_replication_role = DEFAULT")
            for table in tables:  # the rows above name their ids: move the id sequences past them
                cursor.execute(f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), (SELECT max(id) FROM {table}))")
        raw.commit()
    finally:
        raw.close()
    t0 = time.perf_counter()
    factory = make_session_factory(engine)
    with session_scope(factory) as s:
        rebuilt = rebuild_boards(s)
    print(f"rebuilt the boards from them: {rebuilt} rows in {time.perf_counter() - t0:.1f} s")
    # a bulk load leaves the planner without statistics (autovacuum gathers them later on a server in use):
    # without them PostgreSQL plans the board's joins for a handful of rows
    with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as conn:
        conn.execute(text("ANALYZE"))
    engine.dispose()
    return token


def reuse_kept(settings: Settings, runs: int) -> str:
    """A database kept from an earlier run put back to the runs seed() wrote (what later runs submitted, finished
    and reran is deleted, in a session that keeps the boards), and a new token of its bench user."""
    from server.security import create_token
    from server.services import build_services

    services = build_services(settings)
    with session_scope(services.factory) as s:
        bench = s.scalar(select(models.User).where(models.User.name == "bench"))
        stored = s.scalar(select(func.count()).select_from(models.Run).where(models.Run.id <= runs))
        rows = s.scalar(select(func.count()).select_from(models.BoardRow))
        if bench is None or stored < runs or not rows:  # an earlier seeding that did not finish
            raise SystemExit(f"the kept database holds {stored} runs and {rows} board rows: drop it and seed again")
    with session_scope(keep_boards(services.factory)) as s:
        s.execute(text("DELETE FROM run WHERE id > :n"), {"n": runs})  # reruns of seeded submissions among them
        s.execute(text("DELETE FROM submission WHERE id > :n"), {"n": runs})
        s.execute(text("UPDATE run SET is_current = true WHERE NOT is_current"))
    with session_scope(services.factory) as s:
        _, token = create_token(s, services.secret_key, s.get_one(models.User, bench.id))
    services.factory.kw["bind"].dispose()
    return token


CHUNK = 20_000  # runs written at a time


def _bulk(cursor, postgresql: bool, table: str, columns: Sequence[str], rows: list[tuple]) -> None:
    names = ", ".join(f'"{c}"' for c in columns)
    if postgresql:
        buffer = io.StringIO()
        csv.writer(buffer).writerows(("\\N" if v is None else v for v in row) for row in rows)
        buffer.seek(0)
        cursor.copy_expert(f"COPY {table} ({names}) FROM STDIN WITH (FORMAT csv, NULL '\\N')", buffer)
    else:
        cursor.executemany(f"INSERT INTO {table} ({names}) VALUES ({', '.join('?' * len(columns))})", rows)


def result(slug: str, keys: list[str], rng: random.Random, failed: bool = False) -> tuple:
    """A sequence_result's status, error, stored summary and metric columns (engine.metrics.catalog order), as
    the worker stores them (server.models.SummaryJSON, result_scores): numbers on the board's metrics, or a
    failure."""
    status = "failed" if failed else "succeeded"
    numbers = {} if failed else {k: rng.uniform(1, 100) for k in keys}
    summary = json.dumps({"sequence": slug, "status": status, **numbers})
    return (status, "RuntimeError: seeded failure" if failed else None, summary, *(numbers.get(k) for k in METRICS))


def finish_one(factory, keys: list[str]) -> int:
    """One more run finishes, as a worker finishes it (its results, then its status), in a session of the
    service's (its boards drained before the commit); returns its id. Its results name a machine of their own,
    so it is a row of its own (the bench's submissions share one config, whose repeats would share a row)."""
    with session_scope(factory) as s:
        run = s.scalar(select(models.Run).where(models.Run.status == "queued").order_by(models.Run.id.desc()).limit(1))
        assert run is not None, "the submissions queue runs for this to finish"
        rng = random.Random(run.id)
        for q in run.submission.scenario.sequences:
            machine = {**PROVENANCE, "cpu_model": f"bench machine {run.id}"}
            summary = SequenceSummary.model_validate(
                {"sequence": q.slug, "status": "succeeded", "provenance": machine}
                | {k: rng.uniform(1, 100) for k in keys}
            )
            s.add(models.SequenceResult(run_id=run.id, sequence_id=q.id, status="succeeded", metrics=summary))
        run.status, run.finished_at = "succeeded", utcnow()
        return run.id


@contextmanager
def scratch_postgresql(server_url: str, kept: str | None = None) -> Iterator[tuple[str, bool]]:
    """A fresh database on the PostgreSQL server of `server_url`, dropped afterwards; with `kept`, the database
    of that name, created when missing and kept. Yields its URL and whether it already existed."""
    name = kept or f"nerfslam_load_{uuid.uuid4().hex[:8]}"
    admin = create_engine(normalize_url(server_url), isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        existed = conn.scalar(text("SELECT 1 FROM pg_database WHERE datname = :n"), {"n": name}) is not None
        if not existed:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield server_url.rsplit("/", 1)[0] + f"/{name}", existed
    finally:
        if not kept:
            with admin.connect() as conn:
                conn.execute(
                    text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :n"), {"n": name}
                )
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}"'))
        admin.dispose()


def percentile(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100)[int(q) - 1] if len(values) > 1 else values[0]


def timed(get) -> tuple[float, httpx.Response]:
    t = time.perf_counter()
    resp = get()
    resp.raise_for_status()
    return (time.perf_counter() - t) * 1000, resp


def client(kind: str, requests: int | None, deadline: float, site: str, auth: dict[str, str]) -> list[float]:
    """One client's latencies [ms]: board JSON pages, board pages or quick submissions, one after another until
    the deadline (or `requests` of them)."""
    found: list[float] = []
    base = f"{site}/api/v1"
    with httpx.Client(timeout=60) as http:
        while time.monotonic() < deadline and (requests is None or len(found) < requests):
            if kind == "board JSON":
                ms, _ = timed(lambda: http.get(f"{base}/leaderboards/demo-lab"))
            elif kind == "board page":
                ms, _ = timed(lambda: http.get(f"{site}/scenarios/demo-lab"))
            else:
                ms, _ = timed(lambda: http.post(f"{base}/runs", headers=auth, json=SUBMISSION))
            found.append(ms)
    return found


def finisher(settings: Settings, sites: list[str], deadline: float, every: float) -> list[float]:
    """Beside the clients: every `every` s a queued run finishes (as a worker's last sequence finishes it); per
    run, the time [ms] from its commit until the board JSON of every API process lists it (each process asked
    in a thread of its own, one request after another, so a process is not asked only after another answered)."""
    engine = make_engine(settings.resolved_database_url)
    factory = keep_boards(make_session_factory(engine))
    keys = [c.metric.key for c in load_manifest(settings.scenarios_file).get("demo-lab").columns]  # type: ignore[union-attr]
    found = []
    with ExitStack() as stack:
        clients = {site: stack.enter_context(httpx.Client(timeout=60)) for site in sites}
        threads = stack.enter_context(ThreadPoolExecutor(len(sites)))
        time.sleep(every)
        totals = {site: _total(clients[site], site) for site in sites}

        def listed(site: str) -> float:
            # each finished run is a row of its own (finish_one: its own machine)
            while _total(clients[site], site) <= totals[site]:
                time.sleep(0.002)
            totals[site] += 1
            return time.perf_counter()

        while time.monotonic() < deadline:
            with session_scope(factory) as s:
                if s.scalar(select(models.Run.id).where(models.Run.status == "queued").limit(1)) is None:
                    time.sleep(0.05)
                    continue
            finish_one(factory, keys)
            committed = time.perf_counter()
            found.append((max(threads.map(listed, sites)) - committed) * 1000)
            time.sleep(every)
    engine.dispose()
    return found


def _total(http: httpx.Client, site: str) -> int:
    return http.get(f"{site}/api/v1/leaderboards/demo-lab", params={"limit": 1}).json()["total"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument(
        "--requests", type=int, default=0, help="stop after this many requests of each kind (default: at --max-seconds)"
    )
    parser.add_argument("--max-seconds", type=float, default=60)
    parser.add_argument("--api-processes", type=int, default=1, help="API processes (`nerfslam serve`) on one database")
    parser.add_argument("--postgresql", metavar="URL", help="a database URL on the PostgreSQL server to load")
    parser.add_argument("--broker", metavar="URL", default="", help="the Celery broker (default: the embedded one)")
    parser.add_argument("--keep", action="store_true", help="keep the seeded PostgreSQL database and reuse it")
    args = parser.parse_args()
    if args.keep and not args.postgresql:
        parser.error("--keep needs --postgresql (an embedded data folder is fresh every run)")
    if args.postgresql:
        with scratch_postgresql(args.postgresql, f"nerfslam_load_kept_{args.runs}" if args.keep else None) as found:
            return load(args, *found)
    return load(args, "")


def load(args: argparse.Namespace, database_url: str, seeded: bool = False) -> int:
    data_dir = Path(tempfile.mkdtemp(prefix="nerfslam-load-"))
    settings = Settings(data_dir=data_dir, token_secret="bench", database_url=database_url, broker_url=args.broker)
    upgrade_database(settings.resolved_database_url)
    t0 = time.perf_counter()
    if seeded:
        token = reuse_kept(settings, args.runs)
        print(f"reusing the kept database of {args.runs} seeded runs ({time.perf_counter() - t0:.1f} s to put it back)")
    else:
        token = seed(settings, args.runs)
        print(
            f"seeded {args.runs} runs in {time.perf_counter() - t0:.1f} s ({settings.resolved_database_url.split(':')[0]})"
        )
    servers, sites = [], []
    for _ in range(args.api_processes):
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        servers.append(
            subprocess.Popen(
                [sys.executable, "-m", "engine.cli", "serve", "--no-worker", "--no-access-log", "--port", str(port)],
                env=worker_env(settings),
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        sites.append(f"http://127.0.0.1:{port}")
    board_urls = [f"{site}/api/v1/leaderboards/demo-lab" for site in sites]
    auth = {"Authorization": f"Bearer {token}"}
    try:
        from server.demo import wait_healthy

        for site, server in zip(sites, servers):
            wait_healthy(site, server)
        colds = [timed(lambda url=url: httpx.get(url, timeout=600)) for url in board_urls]
        total = colds[0][1].json()["total"]
        cold_page = [timed(lambda site=site: httpx.get(f"{site}/scenarios/demo-lab", timeout=600))[0] for site in sites]
        # a process's first submission waits for the submission checks' imports (server.configs.warm_up)
        cold_submit = [
            timed(lambda site=site: httpx.post(f"{site}/api/v1/runs", headers=auth, json=SUBMISSION, timeout=600))[0]
            for site in sites
        ]
        print(
            f"cold board over {total} rows (each API process's first GET reads the kept rows): "
            f"JSON {max(ms for ms, _ in colds):.0f} ms, then the page {max(cold_page):.0f} ms; "
            f"the first submission {max(cold_submit):.0f} ms"
        )
        # each client is a process of its own, as the users of a service are: threads of one Python process
        # would also measure how long each waits for that process's GIL behind the others
        readers = max(2, args.clients // 2)
        kinds = ["board JSON"] * (readers // 2) + ["board page"] * (readers - readers // 2)
        kinds += ["submit"] * max(1, args.clients - readers)
        deadline = time.monotonic() + args.max_seconds  # CLOCK_MONOTONIC: one clock for every process
        jobs = [
            (
                kind,
                max(1, args.requests * 2 // len(kinds)) if args.requests else None,
                deadline,
                sites[i % len(sites)],
                auth,
            )
            for i, kind in enumerate(kinds)
        ]
        t0 = time.perf_counter()
        with multiprocessing.get_context("fork").Pool(len(jobs) + 1) as pool:
            visible = pool.apply_async(finisher, (settings, sites, deadline, 1.0))
            done = pool.starmap(client, jobs)
            seen = visible.get()
        wall = time.perf_counter() - t0
        names = sorted(set(kinds))
        latencies = {kind: [ms for (k, *_), found in zip(jobs, done) if k == kind for ms in found] for kind in names}
        print(
            f"warm, {len(jobs)} concurrent clients ({kinds.count('board JSON')} board JSON, "
            f"{kinds.count('board page')} board page, {kinds.count('submit')} submitting) on {len(sites)} API "
            f"process(es) for {wall:.1f} s, a run finishing every second beside them; then one client alone:"
        )
        alone = {}  # one client at a time, nothing else asked of the server: the boards' own cost
        with httpx.Client(timeout=60) as http:
            alone["board JSON"] = [timed(lambda: http.get(board_urls[0]))[0] for _ in range(100)]
            alone["board page"] = [timed(lambda: http.get(f"{sites[0]}/scenarios/demo-lab"))[0] for _ in range(40)]
        for title, kind, values in [
            *(("concurrent", k, v) for k, v in latencies.items()),
            ("concurrent", "visible", seen),
            *(("one client", k, v) for k, v in alone.items()),
        ]:
            if values:
                print(
                    f"  {title:<11} {kind:<11} n={len(values):<5} p50 {percentile(values, 50):8.1f} ms   "
                    f"p95 {percentile(values, 95):8.1f} ms"
                )
        print("  (visible: from a finished run's commit until every API process's board lists it)")
        before = httpx.get(board_urls[0], timeout=60).json()["total"]
        engine = make_engine(settings.resolved_database_url)
        factory = keep_boards(make_session_factory(engine))
        keys = [c.metric.key for c in load_manifest(settings.scenarios_file).get("demo-lab").columns]  # type: ignore[union-attr]
        t0 = time.perf_counter()
        finish_one(factory, keys)
        commit = (time.perf_counter() - t0) * 1000
        ms, resp = timed(lambda: httpx.get(board_urls[0], timeout=300))
        assert resp.json()["total"] == before + 1, "a finished run must enter the board"
        print(f"a run finishing (its transaction, boards included): {commit:.0f} ms; the next board JSON: {ms:.0f} ms")
        with session_scope(factory) as s:  # a seeded run not rerun yet (a kept database's earlier runs reran some)
            first = s.scalar(
                select(func.min(models.Run.id)).where(models.Run.is_current.is_(True), models.Run.status == "succeeded")
            )
        rerun = httpx.post(f"{sites[0]}/api/v1/runs/{first}/rerun", headers=auth, timeout=60)
        rerun.raise_for_status()
        ms, resp = timed(lambda: httpx.get(board_urls[0], timeout=300))
        assert resp.json()["total"] == before, "a rerun's old run must leave the board"
        print(f"the board JSON after a rerun: {ms:.0f} ms ({before} rows)")
        engine.dispose()
    finally:
        for server in servers:
            server.terminate()
            server.wait(30)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    sys.exit(main())
