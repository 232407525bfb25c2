"""Fault injection on the service: N real workers on PostgreSQL and Redis, a stream of submissions, and faults
on a schedule; nothing submitted may be lost or done twice, and every failure must say why.

    python bench/chaos.py [--minutes 10] [--workers 3] [--submit-every 12] [--fault-every 30] [--drain 300]

The bench starts its own PostgreSQL (initdb in a scratch folder) and Redis on free loopback ports, so it never
touches the machine's; the API (`nerfslam serve --no-worker`) and the Celery workers run on them with short
leases (docs/deploy.md), on the tiny dataset of the tests (tests/support/service.py: 8 frames of 64x48 per
sequence, two sequences a run). A supervisor restarts whatever is down, as a deployment's restart policy would.
Every --fault-every seconds the next fault of the cycle strikes:

- SIGKILL of a random worker's process group (main process and pool child);
- SIGKILL of the API, restarted 3 s later;
- SIGKILL of Redis, restarted at once, empty (no persistence: every queued message is gone);
- an immediate shutdown of PostgreSQL (SIGQUIT, as a crash), restarted 3 s later;
- a full disk for the artifact folder for 20 s: every open for writing under it fails with ENOSPC in the API
  and the workers (a sitecustomize the bench puts on their PYTHONPATH), as a full volume answers.

Submissions go out every --submit-every seconds, each with an Idempotency-Key and retried with the same key
until answered (a client's retry after a dropped connection); a reader polls the runs list and the board
every second. After the last fault the bench waits up to --drain seconds for every run to end, then prints
what was submitted, finished, failed (with the reasons), lost (acknowledged but never ended, or not stored) and
duplicated (a second run for one key, a second result or artifact row for one sequence), and what the
submitter and the reader saw (error rate, p50/p95 latency). docs/benchmarks.md records a run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import random
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import Counter
from pathlib import Path

import httpx
from sqlalchemy import text

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the tests' tiny dataset (tests/support/service.py)

from server.db import make_engine, upgrade_database  # noqa: E402
from server.embedded import worker_env  # noqa: E402
from server.settings import Settings  # noqa: E402
from tests.support.service import TINY_ENGINE, tiny_manifest, write_tiny_dataset  # noqa: E402

ENGINE = [*TINY_ENGINE, "tracking.iters=5"]  # about a second or two per sequence on an idle core
FAULTS = ("kill worker", "kill API", "restart Redis", "restart PostgreSQL", "full disk")

# imported first by every Python process of the service (PYTHONPATH): while the flag file exists, an open for
# writing under the artifact folder fails as on a full volume
SITECUSTOMIZE = """
import builtins, errno, io, os
_flag, _dir = os.environ.get("CHAOS_DISK_FULL_FLAG"), os.environ.get("CHAOS_DISK_DIR")
if _flag and _dir:
    _open = io.open

    def _full(file, mode="r", *args, **kwargs):
        if any(c in mode for c in "wax+") and os.path.exists(_flag):
            try:
                path = os.path.abspath(os.fspath(file))
            except TypeError:
                path = ""
            if path.startswith(_dir):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
        return _open(file, mode, *args, **kwargs)

    io.open = builtins.open = _full
"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def as_postgres(argv: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: as root, run it as the `postgres` user."""
    return ["runuser", "-u", "postgres", "--", *argv] if os.geteuid() == 0 else argv


class Managed:
    """A child process the supervisor keeps running unless it is held down (a fault's downtime)."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str] | None, log: Path) -> None:
        self.name, self.argv, self.env, self.log = name, argv, env, log
        self.proc: subprocess.Popen | None = None
        self.down_until = 0.0
        self.restarts = 0

    def start(self) -> None:
        with self.log.open("ab") as out:
            self.proc = subprocess.Popen(
                self.argv, env=self.env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
            )

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self, sig: int = signal.SIGKILL, down_s: float = 0.0) -> None:
        self.down_until = time.monotonic() + down_s
        if self.alive():
            assert self.proc is not None
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)
            self.proc.wait(60)

    def keep_up(self) -> None:
        if not self.alive() and time.monotonic() >= self.down_until:
            self.restarts += 1
            self.start()

    def stop(self) -> None:
        if self.alive():
            assert self.proc is not None
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()


class Seen:
    """What a user saw: per kind of request, latencies of answered ones and the count of errors."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.ms: dict[str, list[float]] = {}
        self.errors: Counter[str] = Counter()
        self.total: Counter[str] = Counter()

    def note(self, kind: str, ms: float, ok: bool) -> None:
        with self.lock:
            self.total[kind] += 1
            if ok:
                self.ms.setdefault(kind, []).append(ms)
            else:
                self.errors[kind] += 1


def pct(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100)[int(q) - 1] if len(values) >= 2 else (values[0] if values else 0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="how long faults and submissions go on")
    parser.add_argument("--workers", type=int, default=3)
    parser.add_argument("--submit-every", type=float, default=12.0, metavar="S")
    parser.add_argument("--fault-every", type=float, default=30.0, metavar="S")
    parser.add_argument("--drain", type=float, default=300.0, metavar="S", help="longest wait for the last runs")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = random.Random(args.seed)

    work = Path(tempfile.mkdtemp(prefix="nerfslam-chaos-"))
    logs = work / "logs"
    logs.mkdir()
    pg_dir, pg_port, redis_port, api_port = work / "pg", free_port(), free_port(), free_port()
    pg_dir.mkdir()
    if os.geteuid() == 0:
        shutil.chown(pg_dir, "postgres", "postgres")
        work.chmod(0o755)
    subprocess.run(
        as_postgres(
            [shutil.which("initdb") or "initdb", "-D", str(pg_dir), "-U", "bench", "--auth=trust", "-E", "UTF8"]
        ),
        check=True,
        stdout=subprocess.DEVNULL,
    )
    postgres = Managed(
        "PostgreSQL",
        as_postgres(
            [
                shutil.which("postgres") or "postgres",
                "-D",
                str(pg_dir),
                "-p",
                str(pg_port),
                "-c",
                "listen_addresses=127.0.0.1",
                "-c",
                f"unix_socket_directories={pg_dir}",
            ]
        ),
        None,
        logs / "postgres.log",
    )
    redis = Managed(
        "Redis",
        ["redis-server", "--port", str(redis_port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
        None,
        logs / "redis.log",
    )
    processes = [postgres, redis]
    try:
        postgres.start()
        redis.start()
        db_url = f"postgresql://bench@127.0.0.1:{pg_port}/postgres"
        engine = make_engine(db_url)
        for _ in range(100):
            try:
                with engine.connect():
                    break
            except Exception:
                time.sleep(0.2)

        data_dir = work / "data"
        data_dir.mkdir()
        dataset = write_tiny_dataset(work / "tiny")
        settings = Settings(
            data_dir=data_dir,
            database_url=db_url,
            broker_url=f"redis://127.0.0.1:{redis_port}/0",
            token_secret="chaos",
            scenarios_file=tiny_manifest(work / "tiny.json"),
            max_active_runs=0,
            max_runs_per_day=0,
            max_writes_per_minute=0,
            heartbeat_s=2.0,
            lease_s=10.0,
            sweep_interval_s=2.0,
            requeue_after_s=15.0,
            eval_samples=20_000,
            worker_threads=1,
        )
        upgrade_database(db_url)
        from server.db import session_scope
        from server.security import create_token, create_user
        from server.services import build_services

        services = build_services(settings)
        with session_scope(services.factory) as s:
            token = create_token(s, services.secret_key, create_user(s, "chaos"))[1]
            admin = create_token(
                s, services.secret_key, create_user(s, "ops", is_admin=True), scopes=["submit", "admin"]
            )[1]
        services.factory.kw["bind"].dispose()

        shim = work / "shim"
        shim.mkdir()
        (shim / "sitecustomize.py").write_text(SITECUSTOMIZE)
        flag = work / "disk-full"
        env = worker_env(settings)
        env.update(
            PYTHONPATH=os.pathsep.join([str(shim), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
            CHAOS_DISK_FULL_FLAG=str(flag),
            CHAOS_DISK_DIR=str(settings.artifact_root),
        )
        api = Managed(
            "API",
            [sys.executable, "-m", "engine.cli", "serve", "--no-worker", "--no-access-log", "--port", str(api_port)],
            env,
            logs / "api.log",
        )
        celery = [sys.executable, "-m", "celery", "-A", "worker.celery_app", "worker", "-c", "1", "--loglevel", "INFO"]
        workers = [
            Managed(f"worker {i}", [*celery, "-n", f"chaos-{i}@%h"], env, logs / f"worker-{i}.log")
            for i in range(args.workers)
        ]
        processes += [api, *workers]
        api.start()
        for w in workers:
            w.start()
        base = f"http://127.0.0.1:{api_port}/api/v1"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{base}/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.5)
        resp = httpx.post(
            f"{base}/datasets",
            json={"name": "tiny", "root": str(dataset)},
            headers={"Authorization": f"Bearer {admin}"},
        )
        assert resp.status_code == 201, resp.text

        stop, seen = threading.Event(), Seen()
        acknowledged: dict[str, int] = {}  # Idempotency-Key -> run id
        unanswered: list[str] = []
        faults: list[tuple[float, str]] = []
        t0 = time.monotonic()

        def supervise() -> None:
            while not stop.is_set():
                for p in processes:
                    p.keep_up()
                time.sleep(0.5)

        def submit() -> None:
            i = 0
            auth = {"Authorization": f"Bearer {token}"}
            with httpx.Client(timeout=30) as http:
                while not stop.is_set():
                    i += 1
                    key = uuid.uuid4().hex
                    body = {"method_name": f"chaos {i}", "scenario": "tiny", "preset": "quick", "overrides": ENGINE}
                    give_up = time.monotonic() + 180
                    while time.monotonic() < give_up:
                        start = time.perf_counter()
                        try:
                            r = http.post(f"{base}/runs", json=body, headers={**auth, "Idempotency-Key": key})
                            ok = r.status_code in (200, 202)
                        except httpx.HTTPError:
                            r, ok = None, False
                        seen.note("submit", (time.perf_counter() - start) * 1000, ok)
                        if ok and r is not None:
                            acknowledged[key] = r.json()["id"]
                            break
                        time.sleep(1.0)
                    else:
                        unanswered.append(key)
                    stop.wait(args.submit_every)

        def read() -> None:
            with httpx.Client(timeout=30) as http:
                while not stop.is_set():
                    for kind, url in (("runs list", f"{base}/runs?limit=20"), ("board", f"{base}/leaderboards/tiny")):
                        start = time.perf_counter()
                        try:
                            ok = http.get(url).status_code == 200
                        except httpx.HTTPError:
                            ok = False
                        seen.note(kind, (time.perf_counter() - start) * 1000, ok)
                    stop.wait(1.0)

        def strike(n: int) -> None:
            fault = FAULTS[n % len(FAULTS)]
            faults.append((time.monotonic() - t0, fault))
            if fault == "kill worker":
                rng.choice(workers).kill(signal.SIGKILL, down_s=2.0)
            elif fault == "kill API":
                api.kill(signal.SIGKILL, down_s=3.0)
            elif fault == "restart Redis":
                redis.kill(signal.SIGKILL)
            elif fault == "restart PostgreSQL":
                postgres.kill(signal.SIGQUIT, down_s=3.0)
            else:
                flag.touch()
                threading.Timer(20.0, lambda: flag.unlink(missing_ok=True)).start()

        threads = [threading.Thread(target=f, daemon=True) for f in (supervise, submit, read)]
        for t in threads:
            t.start()
        end, n = t0 + args.minutes * 60, 0
        while time.monotonic() < end:
            time.sleep(min(args.fault_every, max(0.0, end - time.monotonic())))
            if time.monotonic() < end:
                strike(n)
                n += 1
        submitting_stopped = time.monotonic()
        faulty_s = submitting_stopped - t0
        # no more submissions or faults; the reader and the supervisor go on while the last runs end
        submitter = threads[1]
        stop.set()
        submitter.join(200)
        flag.unlink(missing_ok=True)
        stop.clear()
        threads = [threading.Thread(target=f, daemon=True) for f in (supervise,)]
        for t in threads:
            t.start()
        ids = sorted(set(acknowledged.values()))
        drain_end = time.monotonic() + args.drain
        terminal = ("succeeded", "partial", "failed", "cancelled")
        while time.monotonic() < drain_end:
            try:
                with engine.connect() as conn:
                    open_runs = conn.execute(
                        text(
                            "SELECT count(*) FROM run WHERE status NOT IN ('succeeded', 'partial', 'failed', 'cancelled')"
                        )
                    ).scalar()
            except Exception:  # PostgreSQL still restarting
                open_runs = -1
            if open_runs == 0:
                break
            time.sleep(2.0)
        drained_s = time.monotonic() - submitting_stopped
        stop.set()

        with engine.connect() as conn:
            runs = {
                row.id: row
                for row in conn.execute(
                    text(
                        "SELECT r.id, r.status, r.failure_reason, s.idempotency_key FROM run r "
                        "JOIN submission s ON s.id = r.submission_id"
                    )
                )
            }
            per_key = Counter(row.idempotency_key for row in runs.values())
            dup_results = conn.execute(
                text(
                    "SELECT count(*) FROM (SELECT run_id, sequence_id FROM sequence_result GROUP BY 1, 2 HAVING count(*) > 1) d"
                )
            ).scalar()
            dup_artifacts = conn.execute(
                text(
                    "SELECT count(*) FROM (SELECT run_id, sequence_id, kind FROM artifact GROUP BY 1, 2, 3 "
                    "HAVING count(*) > 1) d"
                )
            ).scalar()
            reclaimed = conn.execute(text("SELECT count(*) FROM sequence_task WHERE claim_count > 1")).scalar()
            errors = Counter(
                (row.error or "").split(":")[0][:80]
                for row in conn.execute(text("SELECT error FROM sequence_result WHERE status <> 'succeeded'"))
            )

        statuses = Counter(runs[i].status for i in ids if i in runs)
        not_stored = [i for i in ids if i not in runs]
        lost = [i for i in ids if i in runs and runs[i].status not in terminal] + not_stored
        failed = [i for i in ids if i in runs and runs[i].status in ("failed", "partial")]
        unexplained = [i for i in failed if not (runs[i].failure_reason or "").strip()]
        duplicated = sum(c - 1 for k, c in per_key.items() if k in acknowledged) + dup_results + dup_artifacts

        print(
            f"{args.workers} workers, {faulty_s / 60:.1f} min of faults, drained in {drained_s:.0f} s; work in {work}"
        )
        print("faults: " + ", ".join(f"{fault} x{count}" for fault, count in Counter(f for _, f in faults).items()))
        print("restarts by the supervisor: " + ", ".join(f"{p.name} {p.restarts}" for p in processes))
        print(f"submitted (acknowledged): {len(ids)}   never answered within 180 s: {len(unanswered)}")
        print(f"finished: {sum(statuses[s] for s in terminal)}   " + "  ".join(f"{s} {statuses[s]}" for s in terminal))
        print(
            f"failed or partial: {len(failed)}, with a reason: {len(failed) - len(unexplained)}, without: {len(unexplained)}"
        )
        for reason, count in Counter((runs[i].failure_reason or "")[:110] for i in failed).most_common(8):
            print(f"  {count} x {reason}")
        for reason, count in errors.most_common(6):
            print(f"  sequence errors: {count} x {reason}")
        print(f"lost: {len(lost)} {lost[:10]}   duplicated: {duplicated} (runs per key, results, artifacts)")
        print(f"sequences claimed more than once (re-run after a fault, one result each): {reclaimed}")
        for kind in ("submit", "runs list", "board"):
            ms = seen.ms.get(kind, [])
            rate = seen.errors[kind] / max(1, seen.total[kind])
            print(
                f"user saw, {kind}: {seen.total[kind]} requests, {100 * rate:.1f}% errors, "
                f"p50 {pct(ms, 50):.0f} ms, p95 {pct(ms, 95):.0f} ms"
            )
        return 0 if not lost and not duplicated and not unexplained and not unanswered else 1

    finally:
        for p in reversed(processes):
            p.stop()


if __name__ == "__main__":
    sys.exit(main())
