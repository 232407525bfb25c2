"""API memory under concurrent mesh uploads: C clients each POST one OBJ of S MB to /api/v1/external-runs.

    python bench/upload_memory.py [--clients 3] [--mb 32]

Serves the API alone (`nerfslam serve --no-worker`, embedded SQLite) on 127.0.0.1 and samples its resident memory
(VmRSS, every 20 ms) before and while the uploads run; prints each upload's status and time, the API's baseline,
peak and increase, and the peak of the decoding children beside it (each mesh is decoded in a child process with
an address-space limit, NERFSLAM_MAX_DECODE_MB; docs/rest.md, "External results"). Linux only (/proc).
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

from server.db import session_scope, upgrade_database
from server.embedded import worker_env
from server.settings import Settings

SCENARIO, SEQUENCE = "demo-lab", "room-a"  # synthetic: the trajectory is checked for its rows alone until generated


def rss_kb(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def obj_of(megabytes: float, path: Path) -> None:
    """A grid of triangles whose OBJ text is about `megabytes` MB."""
    side = int((megabytes * 1024 * 1024 / 67) ** 0.5)  # per vertex: one `v` line and two `f` lines, ~67 B
    with path.open("w") as f:
        for i in range(side):
            f.writelines(f"v {i * 0.01:.4f} {j * 0.01:.4f} {((i * j) % 13) * 0.001:.4f}\n" for j in range(side))
        for i in range(side - 1):
            for j in range(side - 1):
                a = i * side + j + 1
                f.write(f"f {a} {a + 1} {a + side}\nf {a + 1} {a + side + 1} {a + side}\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=3)
    parser.add_argument("--mb", type=float, default=32.0, help="size of each OBJ")
    args = parser.parse_args()

    data_dir = Path(tempfile.mkdtemp(prefix="nerfslam-upload-"))
    settings = Settings(data_dir=data_dir, token_secret="bench", max_writes_per_minute=0)
    upgrade_database(settings.resolved_database_url)
    from server.security import create_token, create_user
    from server.services import build_services

    services = build_services(settings)
    with session_scope(services.factory) as s:
        user = create_user(s, "bench", max_active_runs=0, max_runs_per_day=0, max_writes_per_minute=0)
        token = create_token(s, services.secret_key, user)[1]
    services.factory.kw["bind"].dispose()
    mesh = data_dir / "upload.obj"
    obj_of(args.mb, mesh)
    trajectory = "".join(f"{i} {0.01 * i} 0 0 0 0 0 1\n" for i in range(120)).encode()
    print(f"{args.clients} uploads of {mesh.stat().st_size / 2**20:.1f} MB OBJ each")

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
    try:
        from server.demo import wait_healthy

        wait_healthy(site, server)
        httpx.get(f"{site}/api/v1/scenarios", timeout=60)  # warm: routes, manifest, first session
        time.sleep(1.0)
        baseline = rss_kb(server.pid)
        peak, child_peak, stop = [baseline], [0], threading.Event()

        def sample() -> None:
            while not stop.is_set():
                peak[0] = max(peak[0], rss_kb(server.pid))
                child_peak[0] = max(child_peak[0], sum(rss_kb(c) for c in children(server.pid)))
                time.sleep(0.02)

        results: list[tuple[int, float]] = []

        def upload() -> None:
            t0 = time.perf_counter()
            with mesh.open("rb") as f:
                resp = httpx.post(
                    f"{site}/api/v1/external-runs",
                    data={"method_name": "upload bench", "scenario": SCENARIO, "sequences": SEQUENCE},
                    files={f"mesh:{SEQUENCE}": ("m.obj", f), f"trajectory:{SEQUENCE}": ("t.txt", trajectory)},
                    headers={"Authorization": f"Bearer {token}"},
                    timeout=600,
                )
            results.append((resp.status_code, time.perf_counter() - t0))
            if resp.status_code != 202:
                print(f"  upload refused: {resp.status_code} {resp.text[:300]}")

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        threads = [threading.Thread(target=upload) for _ in range(args.clients)]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.perf_counter() - t0
        stop.set()
        sampler.join()
    finally:
        server.terminate()
        server.wait(timeout=30)
    for status, seconds in sorted(results, key=lambda r: r[1]):
        print(f"  upload: {status} in {seconds:.1f} s")
    rise = (peak[0] - baseline) / 1024
    print(f"wall {wall:.1f} s for all {args.clients}")
    print(f"API resident memory: baseline {baseline / 1024:.0f} MB, peak {peak[0] / 1024:.0f} MB, rise {rise:.0f} MB")
    print(f"decoding children at once: peak {child_peak[0] / 1024:.0f} MB together (outside the API process)")
    print(f"rise / 200 MB target: {rise / 200:.2f}")
    return 0 if all(s == 202 for s, _ in results) else 1


if __name__ == "__main__":
    sys.exit(main())
