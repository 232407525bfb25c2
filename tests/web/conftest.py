"""The web tests' world: a migrated database seeded through the service's models (the runs of
tests/support/web_scene.py), artifacts on disk, the app served by uvicorn on 127.0.0.1 (random port, in a
thread) and one headless Chromium.
"""

from __future__ import annotations

import hashlib
import json
import socket
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from tests.support.web_scene import (
    FAILED_ERROR,
    FAILED_LOG,
    FAILED_SEQUENCE,
    GT_FRAMES,
    LAB_KEYS,
    LAB_RUNS,
    PRACTICAL_KEYS,
    PRACTICAL_RUNS,
    QUICK_RUN,
    UNOFFICIAL_RUN,
    circle_poses,
    coloured_box,
    coloured_mesh,
    estimated_poses,
    scored_sphere,
    sequence_offsets,
    write_ground_truth,
)

from engine.config import CONFIG_VERSION, load_config
from engine.data import open_sequence
from engine.metrics.trajectory import write_tum_trajectory
from engine.pipeline import evaluate_external
from engine.results import SequenceStatus, SequenceSummary
from server.configs import track_changes

ARTIFACTS_DIR = Path(__file__).resolve().parents[2] / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@dataclass
class Site:
    """The running app and what was seeded into it."""

    base_url: str
    runs: dict[str, int] = field(default_factory=dict)  # seeded run name -> run id
    services: object = None

    def url(self, path: str) -> str:
        return self.base_url + path


def _summary(sequence: str, keys: list[str], values: list[float], offset: float) -> SequenceSummary:
    return SequenceSummary(
        sequence=sequence, status=SequenceStatus.SUCCEEDED, **{k: v + offset for k, v in zip(keys, values)}
    )


def seed(services, dataset_root: Path) -> dict[str, int]:
    """Insert every seeded row through the service's models and write the artifacts; returns the run ids."""
    from sqlalchemy import select

    from server import lifecycle, models
    from server.db import session_scope, utcnow
    from server.security import create_token, create_user

    now = utcnow()
    ids: dict[str, int] = {}
    with session_scope(services.factory) as s:
        token, _ = create_token(s, services.secret_key, create_user(s, "web-tests"))
        s.add(models.Dataset(name="replica", root=str(dataset_root), sequences_found=["room0"]))
        scenarios = {sc.slug: sc for sc in s.scalars(select(models.Scenario))}

        def submission(
            name: str,
            scenario: str,
            field_type: str | None,
            structure: str,
            renderer: str,
            overrides: tuple[str, ...] = (),
            track: str = "paper",
        ):
            """An engine submission on a preset (the paper's, the lab board's default track), `overrides` on top,
            or (field_type None) an external one without config; its protocol changes as the service finds them."""
            experiment = (
                None
                if field_type is None
                else load_config(
                    preset=track,
                    overrides=[
                        f"field.type={field_type}",
                        f"field.structure={structure}",
                        f"renderer.type={renderer}",
                        *overrides,
                    ],
                )
            )
            config = None if experiment is None else experiment.model_dump(mode="json")
            sc = scenarios[scenario]
            sub = models.Submission(
                scenario=sc,
                token_id=token.id,
                kind="external" if config is None else "engine",
                method_name=f"run {name}",
                preset=None if config is None else track,
                overrides=list(overrides),
                track=track,
                protocol_changes=[] if experiment is None else track_changes(experiment, track),
                config=config,
                config_version=None if experiment is None else CONFIG_VERSION,
                config_sha256=None if config is None else hashlib.sha256(json.dumps(config).encode()).hexdigest(),
                sequence_slugs=[q.slug for q in sc.sequences],
                request_sha256=hashlib.sha256(name.encode()).hexdigest(),
            )
            s.add(sub)
            return sub

        def finished_run(
            name, scenario, spec, keys, status="succeeded", failed: str | None = None, overrides=(), track="paper"
        ):
            field_type, structure, renderer, values = spec
            sub = submission(name, scenario, field_type, structure, renderer, overrides, track)
            run = models.Run(number=1, status=status, started_at=now - timedelta(minutes=30), finished_at=now)
            sub.runs.append(run)
            sequences = scenarios[scenario].sequences
            for seq, offset in zip(sequences, sequence_offsets(len(sequences))):
                if seq.slug == failed:
                    summary = SequenceSummary(sequence=seq.slug, status=SequenceStatus.FAILED, error=FAILED_ERROR)
                    run.results.append(
                        models.SequenceResult(sequence=seq, status=summary.status, error=FAILED_ERROR, metrics=summary)
                    )
                else:
                    run.results.append(
                        models.SequenceResult(
                            sequence=seq,
                            status=SequenceStatus.SUCCEEDED,
                            metrics=_summary(seq.slug, keys, values, offset),
                        )
                    )
            s.flush()
            ids[name] = run.id
            return run

        for name, spec in LAB_RUNS.items():
            finished_run(name, "lab", spec, LAB_KEYS)
        for name, spec in PRACTICAL_RUNS.items():
            finished_run(name, "practical", spec, PRACTICAL_KEYS)
        failed = finished_run("J", "lab", LAB_RUNS["B"], LAB_KEYS, status="partial", failed=FAILED_SEQUENCE)
        # the best numbers of all, on 12 frames of each sequence: unofficial, never ranked (UNOFFICIAL_RUN)
        finished_run("U", "lab", UNOFFICIAL_RUN, LAB_KEYS, overrides=("max_frames=12",))
        # a run of the quick preset: ranked on the quick track only (QUICK_RUN)
        finished_run("K", "lab", QUICK_RUN, LAB_KEYS, track="quick")

        queued = submission("Q", "lab", "hash", "decoupled", "sdf_surface")
        queued_run = lifecycle.new_run(1, scenarios["lab"].sequences)
        for task in queued_run.tasks:
            task.enqueued_at = now  # recent: the sweeper leaves it
        queued.runs.append(queued_run)
        running = submission("R", "lab", "factorisation", "decoupled", "sdf_direct")
        running_run = lifecycle.new_run(1, scenarios["lab"].sequences)
        running_run.status, running_run.started_at, running_run.claim_count = "running", now, 1
        room0 = next(q for q in scenarios["lab"].sequences if q.slug == "room0")
        for task in running_run.tasks:
            task.enqueued_at = now
            if task.sequence is room0:  # held by a live worker: its lease runs for a day
                task.status, task.worker, task.claim_count = "running", "test-worker", 1
                task.claim_token, task.lease_expires_at = "t" * 32, now + timedelta(days=1)
                task.started_at = now - timedelta(seconds=20)  # 10 frames in 20 s: 2 s a frame
        running.runs.append(running_run)
        running_run.progress.append(
            models.Progress(sequence=room0, frames_done=10, total=20, stage="tracking", ate_cm=0.84, updated_at=now)
        )
        s.flush()
        ids["Q"], ids["R"] = queued.runs[0].id, running_run.id

        run_a = s.get(models.Run, ids["A"])
        attach_artifact(services, s, run_a, room0, "mesh", lambda p: coloured_mesh().write_ply(p))
        est = estimated_poses(circle_poses())
        attach_artifact(
            services,
            s,
            run_a,
            room0,
            "trajectory_tum",
            lambda p: write_tum_trajectory(p, est, np.arange(GT_FRAMES, dtype=float)),
        )
        # the aligned trajectory as the engine stores it: evaluate_external on the ground truth written here
        scored = evaluate_external(
            open_sequence(dataset_root / "room0"),
            None,
            services.store.path(f"runs/{run_a.id}/room0/trajectory.txt"),
            services.store.path(f"runs/{run_a.id}/room0/scored"),
        )
        plot = json.loads(scored.files["trajectory_plot"].read_text())
        # keyframes as an engine run names them (another system's trajectory has none): every 5th frame
        plot["keyframes"] = [{"frame": f, "c2w": circle_poses()[f].tolist()} for f in range(0, GT_FRAMES, 5)]
        attach_artifact(services, s, run_a, room0, "trajectory_plot", lambda p: p.write_text(json.dumps(plot)))
        maps = scored_sphere()
        attach_artifact(services, s, run_a, room0, "accuracy_map", lambda p: maps.accuracy_map().write_ply(p))
        attach_artifact(services, s, run_a, room0, "completion_map", lambda p: maps.completion_map().write_ply(p))
        attach_artifact(services, s, s.get(models.Run, ids["B"]), room0, "mesh", lambda p: coloured_box().write_ply(p))
        curves = {
            "psnr": [18.0 + 10 * (1 - np.exp(-i / 8)) for i in range(40)],
            "depth_l1_cm": [6.0 * np.exp(-i / 10) + 1.0 for i in range(40)],
            "loss": [],
        }
        attach_artifact(services, s, run_a, room0, "curves", lambda p: p.write_text(json.dumps(curves)))
        # a practical run's trajectory stored before trajectory_plot.json existed: drawn without ground truth
        br = next(q for q in scenarios["practical"].sequences if q.slug == "br")
        attach_artifact(
            services,
            s,
            s.get(models.Run, ids["P1"]),
            br,
            "trajectory_tum",
            lambda p: write_tum_trajectory(p, est, np.arange(GT_FRAMES, dtype=float)),
        )
        office4 = next(q for q in scenarios["lab"].sequences if q.slug == FAILED_SEQUENCE)
        attach_artifact(services, s, failed, office4, "log", lambda p: p.write_text(FAILED_LOG + "\n"))
    return ids


def attach_artifact(services, session, run, sequence, kind: str, write) -> None:
    """Write one artifact file where the store keeps it and add its row."""
    from server import models
    from server.storage import ARTIFACT_KINDS, file_digest

    filename, content_type = ARTIFACT_KINDS[kind].filename, ARTIFACT_KINDS[kind].content_type
    relpath = f"{services.store.run_sequence_relpath(run.id, sequence.slug)}/{filename}"
    path = services.store.path(relpath)
    path.parent.mkdir(parents=True, exist_ok=True)
    write(path)
    run.artifacts.append(
        models.Artifact(
            sequence=sequence,
            kind=kind,
            relpath=relpath,
            bytes=path.stat().st_size,
            sha256=file_digest(path),
            content_type=content_type,
        )
    )


@pytest.fixture(scope="session")
def site(tmp_path_factory) -> Site:
    """The app, seeded, served by uvicorn on a random loopback port for the whole session."""
    import uvicorn

    from server.app import create_app
    from server.db import upgrade_database
    from server.settings import Settings

    root = tmp_path_factory.mktemp("web")
    write_ground_truth(root / "replica")
    # a sweep interval longer than the session: the seeded running/queued runs must stay as seeded
    settings = Settings(data_dir=root / "data", token_secret="web-tests", sweep_interval_s=3600)
    settings.ensure_dirs()
    upgrade_database(settings.resolved_database_url)
    app = create_app(settings)
    runs = seed(app.state.services, root / "replica")

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("uvicorn did not start serving the app within 30 s")
        time.sleep(0.05)
    yield Site(base_url=f"http://127.0.0.1:{sock.getsockname()[1]}", runs=runs, services=app.state.services)
    server.should_exit = True
    thread.join(timeout=10)
    sock.close()


@pytest.fixture(scope="session")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser):
    """A fresh page that records every request URL and fails the test on any that leaves loopback
    or on any JavaScript error."""
    from urllib.parse import urlsplit

    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    tab = context.new_page()
    requested: list[str] = []
    errors: list[str] = []
    tab.on("request", lambda request: requested.append(request.url))
    tab.on("pageerror", lambda error: errors.append(str(error)))
    yield tab
    context.close()
    # a blob: URL (the figures' PNG export) names the page that made it and never leaves the browser
    outside = [url for url in requested if urlsplit(url.removeprefix("blob:")).hostname != "127.0.0.1"]
    assert requested, "the test made no request at all"
    assert not outside, f"requests left loopback: {outside}"
    assert not errors, f"JavaScript errors: {errors}"


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    ARTIFACTS_DIR.mkdir(exist_ok=True)
    return ARTIFACTS_DIR
