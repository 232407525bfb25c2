"""Time until a run page's 3D viewer is interactive with a 200k-triangle mesh, in headless Chromium.

    PYTHONPATH=. python bench/viewer_load.py [--triangles 200000] [--loads 5]

Seeds one finished run whose first sequence has a coloured mesh and both distance maps of `--triangles`
triangles each (a wavy height field; at the default the server's decimation limit, so nothing is decimated),
serves the app on 127.0.0.1 and opens its run page `--loads` times, each in a fresh browser context (cold
cache). Prints, per load, the milliseconds from navigation start until the viewer is interactive (the page's
"mesh-viewer-ready" performance mark: the reconstruction fetched and parsed, normals computed, the first frame
drawn; the distance maps load when the error view or the ground truth is first chosen) and the median, and
the time of that first choice (the error view with the ground truth side by side: both maps fetched, parsed,
coloured and drawn). Uses a fresh embedded data
directory (SQLite). The browser and its flags are the web tests' (tests/web/conftest.py, hence PYTHONPATH=.).
"""

from __future__ import annotations

import argparse
import hashlib
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from engine.mesh.distance_map import DistanceMap
from engine.mesh import Mesh
from engine.results import SequenceStatus, SequenceSummary
from tests.web.conftest import CHROMIUM, CHROMIUM_ARGS, attach_artifact


# in the page: choose the error view and the ground truth side by side (both distance maps load), resolve with
# the milliseconds until the viewer is ready again and has drawn
SWITCH_TO_ERROR_VIEW = """() => new Promise((resolve) => {
  const viewer = document.getElementById("mesh-viewer"), start = performance.now();
  new MutationObserver((_, observer) => {
    if (viewer.dataset.state !== "ready") return;
    observer.disconnect();
    requestAnimationFrame(() => requestAnimationFrame(() => resolve(performance.now() - start)));
  }).observe(viewer, { attributes: true, attributeFilter: ["data-state"] });
  for (const [control, value] of [["gt", "side"], ["shading", "error"]]) {
    const select = viewer.querySelector(`[data-control=${control}]`);
    select.value = value;
    select.dispatchEvent(new Event("change"));
  }
})"""


def height_field(triangles: int) -> tuple[np.ndarray, np.ndarray]:
    """A 4 m square floor with 10 cm waves, in about `triangles` triangles (never more)."""
    side = int(np.sqrt(triangles / 2)) + 1  # vertices per side: 2 (side - 1)^2 triangles
    u = np.linspace(-2.0, 2.0, side)
    x, y = np.meshgrid(u, u)
    z = 0.1 * np.sin(3 * x) * np.cos(2 * y)
    vertices = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    i = np.arange(side - 1)
    a = (i[:, None] * side + i[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + side], 1), np.stack([a + 1, a + side + 1, a + side], 1)])
    return vertices, faces


def seed(services, triangles: int) -> int:
    """One external run on the first scenario's first sequence with a mesh and two distance maps."""
    from sqlalchemy import select

    from server import models
    from server.db import session_scope, utcnow
    from server.security import create_token, create_user

    vertices, faces = height_field(triangles)
    distance = np.abs(vertices[:, 2])  # metres: 0 to 10 cm
    with session_scope(services.factory) as s:
        token, _ = create_token(s, services.secret_key, create_user(s, "bench"))
        scenario = s.scalars(select(models.Scenario)).first()
        sequence = scenario.sequences[0]
        submission = models.Submission(
            scenario=scenario,
            token_id=token.id,
            kind="external",
            method_name="200k-triangle mesh",
            overrides=[],
            track="paper",
            sequence_slugs=[sequence.slug],
            request_sha256=hashlib.sha256(b"viewer-load").hexdigest(),
        )
        run = models.Run(number=1, status="succeeded", started_at=utcnow(), finished_at=utcnow())
        submission.runs.append(run)
        s.add(submission)
        summary = SequenceSummary(sequence=sequence.slug, status=SequenceStatus.SUCCEEDED)
        run.results.append(models.SequenceResult(sequence=sequence, status=summary.status, metrics=summary))
        s.flush()
        writers = {
            "mesh": lambda p: Mesh(vertices, faces, (vertices + 2.0) / 4.0).write_ply(p),
            "accuracy_map": lambda p: DistanceMap(vertices, faces, distance).write_ply(p),
            "completion_map": lambda p: DistanceMap(vertices, faces, distance).write_ply(p),
        }
        for kind, write in writers.items():
            attach_artifact(services, s, run, sequence, kind, write)
        return run.id


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--triangles", type=int, default=200_000)
    parser.add_argument("--loads", type=int, default=5)
    args = parser.parse_args()

    import uvicorn
    from playwright.sync_api import sync_playwright

    from server.app import create_app
    from server.db import upgrade_database
    from server.settings import Settings

    with tempfile.TemporaryDirectory() as folder:
        settings = Settings(data_dir=Path(folder) / "data", token_secret="bench", sweep_interval_s=3600)
        settings.ensure_dirs()
        upgrade_database(settings.resolved_database_url)
        app = create_app(settings)
        run_id = seed(app.state.services, args.triangles)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.bind(("127.0.0.1", 0))
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
        threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True).start()
        while not server.started:
            time.sleep(0.05)
        url = f"http://127.0.0.1:{sock.getsockname()[1]}/runs/{run_id}"
        times: list[float] = []
        switches: list[float] = []
        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            for load in range(args.loads):
                context = browser.new_context(viewport={"width": 1400, "height": 1000})
                page = context.new_page()
                page.goto(url)
                page.wait_for_selector("#mesh-viewer[data-state=ready]", timeout=120_000)
                # the viewer marks the moment its first frame is drawn (web/static/js/mesh-viewer.js)
                ready_ms = page.evaluate("performance.getEntriesByName('mesh-viewer-ready')[0].startTime")
                status = page.locator("#mesh-viewer [data-status]").inner_text()
                switch_ms = page.evaluate(SWITCH_TO_ERROR_VIEW)
                times.append(ready_ms)
                switches.append(switch_ms)
                print(
                    f"load {load + 1}: interactive after {ready_ms:.0f} ms ({status.split(' ·')[0]}); "
                    f"first switch to the error view with the ground truth side by side {switch_ms:.0f} ms",
                    flush=True,
                )
                context.close()
            browser.close()
        server.should_exit = True
    print(
        f"interactive: median {statistics.median(times):.0f} ms, max {max(times):.0f} ms over {len(times)} cold loads"
    )
    print(f"first error view + ground truth: median {statistics.median(switches):.0f} ms, max {max(switches):.0f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
