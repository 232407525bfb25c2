"""`nerfslam serve` starts `--workers` embedded workers, and stopped with SIGTERM (what `kill`, the demo and container
runtimes send) stops them."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from engine.process import default_threads
from server.demo import wait_healthy


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(pid: int) -> list[int]:
    """PIDs whose parent is `pid` (from /proc: Linux, as the service's machines)."""
    found = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line)
        except OSError:  # the process ended while we read
            continue
        if fields.get("PPid", "").strip() == str(pid):
            found.append(int(status.parent.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(item.decode().split("=", 1) for item in raw if b"=" in item)


@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_stops_the_embedded_workers(tmp_path, workers):
    port = _free_port()
    serve = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "engine.cli",
            "serve",
            "--data-dir",
            str(tmp_path / "data"),
            "--port",
            str(port),
            "--no-access-log",
            "--workers",
            str(workers),
        ],
        env={k: v for k, v in os.environ.items() if k != "NERFSLAM_WORKER_THREADS"},
    )
    children: list[int] = []
    try:
        wait_healthy(f"http://127.0.0.1:{port}", serve, timeout_s=120)
        children = _children(serve.pid)
        assert len(children) == workers, f"expected {workers} embedded workers as serve's children, found {children}"
        names, threads = set(), set()
        for child in children:
            cmdline = Path(f"/proc/{child}/cmdline").read_text().split("\0")
            assert "celery" in " ".join(cmdline)
            names.add(cmdline[cmdline.index("-n") + 1])
            threads.add(_environ(child)["NERFSLAM_WORKER_THREADS"])
        assert len(names) == workers, f"the workers share a node name: {names}"
        # the cores are split between the workers
        assert threads == {str(max(1, default_threads() // workers))}
        serve.send_signal(signal.SIGTERM)
        assert serve.wait(60) == 128 + signal.SIGTERM
        deadline = time.monotonic() + 10
        while any(_alive(child) for child in children) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(child) for child in children), "a worker outlived the server it belongs to"
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait()
        for child in children:
            if _alive(child):
                os.kill(child, signal.SIGKILL)


def test_workers_must_be_positive(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "engine.cli", "serve", "--data-dir", str(tmp_path), "--workers", "0"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "--workers: expected a whole number of at least 1, got '0'" in proc.stderr
