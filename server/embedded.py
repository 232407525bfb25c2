"""The embedded mode's process helpers: a migrated database, Celery workers beside the API, clean exits.

`nerfslam serve` (server/commands.py) and `nerfslam demo` (server/demo.py) both use these.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from server.settings import Settings

if TYPE_CHECKING:
    from server.services import Services


def open_services(settings: Settings) -> Services:
    """The services on a database migrated to the latest revision (what a command needs before it writes)."""
    from server.db import upgrade_database
    from server.services import build_services

    upgrade_database(settings.resolved_database_url)
    return build_services(settings)


def exit_on_sigterm() -> None:
    """Make SIGTERM raise SystemExit, so `finally` blocks stop the child processes. Python's default
    SIGTERM ends the process at once, and uvicorn re-raises a SIGTERM it caught after its own shutdown:
    without this, `kill` (or the demo stopping its server) would leave the worker running, orphaned."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


def worker_env(settings: Settings) -> dict[str, str]:
    """The environment that gives a worker process the same settings as this one."""
    env = dict(os.environ)
    for name, value in settings.model_dump().items():
        if value is not None and value != "":
            # pydantic-settings reads a dict (or list) setting as JSON
            env[f"NERFSLAM_{name.upper()}"] = json.dumps(value) if isinstance(value, dict | list) else str(value)
    env["NERFSLAM_DATA_DIR"] = str(settings.data_dir.resolve())
    env["NERFSLAM_DATABASE_URL"] = settings.resolved_database_url
    env["NERFSLAM_BROKER_URL"] = settings.resolved_broker_url
    return env


def start_worker(
    settings: Settings, log_file: Path | None = None, name: str | None = None, python: str | None = None
) -> subprocess.Popen:
    """One Celery worker (prefork, concurrency 1) in its own process group; output to `log_file` if given.
    `name` is its Celery node name (default embedded-<this pid>); sequence tasks record it as their worker.
    `python`: the interpreter of another environment (one with other F / G plugins installed); default this one."""
    command = [
        python or sys.executable,
        "-m",
        "celery",
        "-A",
        "worker.celery_app",
        "worker",
        "-c",
        "1",
        "--loglevel",
        "INFO",
        "-n",
        f"{name or f'embedded-{os.getpid()}'}@%h",
    ]
    if log_file is None:
        return subprocess.Popen(command, env=worker_env(settings), start_new_session=True)
    with open(log_file, "ab") as out:  # the child keeps its own copy of the descriptor
        return subprocess.Popen(
            command, env=worker_env(settings), start_new_session=True, stdout=out, stderr=subprocess.STDOUT
        )


def start_workers(settings: Settings, count: int, log_file: Path | None = None) -> list[subprocess.Popen]:
    """`count` embedded workers of one slot each, their output appended to `log_file` if given. Without a worker_threads setting the cores are split
    between them: on a 2-core CPU one run with two torch threads is barely faster than with one
    (docs/benchmarks.md, "make demo"), so two one-thread workers finish two sequences in about half the time."""
    from engine.process import default_threads

    threads = settings.worker_threads or max(1, default_threads() // count)
    shared = settings.model_copy(update={"worker_threads": threads})
    base = f"embedded-{os.getpid()}"
    workers: list[subprocess.Popen] = []
    try:
        for i in range(count):
            workers.append(start_worker(shared, log_file, name=base if count == 1 else f"{base}-{i + 1}"))
    except BaseException:
        stop_workers(workers)
        raise
    return workers


def stop_workers(workers: list[subprocess.Popen], timeout: float = 20.0) -> None:
    """Warm shutdown of every worker at once (a running task finishes its frame and is requeued by the sweeper
    if cut), then kill those still running after `timeout` seconds.

    SIGTERM goes to each worker's main process only: it stops its pool children itself. A SIGTERM to the whole
    group killed a child that could hold the pool's queue lock, and the main process then waited on that lock
    until the SIGKILL (billiard), without removing its heartbeat row."""
    for worker in workers:
        if worker.poll() is None:
            os.kill(worker.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    for worker in workers:
        try:
            worker.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            os.killpg(worker.pid, signal.SIGKILL)
            worker.wait()
