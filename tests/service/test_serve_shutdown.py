"""`nerfslam serve` stopped with SIGTERM (what `kill`, the demo and container runtimes send) stops its worker."""

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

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


def test_sigterm_stops_the_embedded_worker(tmp_path):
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
        ]
    )
    try:
        wait_healthy(f"http://127.0.0.1:{port}", serve, timeout_s=120)
        workers = _children(serve.pid)
        assert len(workers) == 1, f"expected the one embedded worker as serve's child, found {workers}"
        worker = workers[0]
        assert "celery" in Path(f"/proc/{worker}/cmdline").read_text()
        serve.send_signal(signal.SIGTERM)
        assert serve.wait(60) == 128 + signal.SIGTERM
        deadline = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _alive(worker), "the worker outlived the server it belongs to"
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait()
