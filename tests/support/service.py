"""The service tests' helpers: a tiny analytic dataset and its scenario, settings, and an app client.

The tiny dataset ("tiny": Replica-layout sequences of 8 frames at 64x48, two unless a test asks for more) is a
textured plane 1.5 m in front of a camera sliding along x, so depth, poses and the ground-truth mesh are exact by
construction.
tests/service/conftest.py turns these into fixtures.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from urllib.parse import urlsplit, urlunsplit

import numpy as np
import trimesh

from engine.data.sequence import Intrinsics
from engine.data.writers import write_replica
from server.settings import Settings

PG_ADMIN_URL = os.environ.get("NERFSLAM_TEST_PG_URL", "postgresql://root@127.0.0.1:5432/test")


def _worker_redis_url(base: str) -> str:
    """The Redis database of this pytest process: pytest-xdist's worker gwN takes the base URL's database number
    minus N (15, 14, ... by default), so parallel workers never empty each other's queues; a run without xdist
    takes the base database itself."""
    index = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
    parts = urlsplit(base)
    database = int(parts.path.lstrip("/") or 0) - index
    if database < 1:  # database 0 is everyone's default: the tests never empty it
        raise RuntimeError(
            f"NERFSLAM_TEST_REDIS_URL={base} leaves no Redis database for xdist worker gw{index}: "
            "give it a higher database number or run fewer workers (-n)"
        )
    return urlunsplit(parts._replace(path=f"/{database}"))


REDIS_URL = _worker_redis_url(os.environ.get("NERFSLAM_TEST_REDIS_URL", "redis://127.0.0.1:6379/15"))
TINY = Intrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=32.0, cy=24.0)
PLANE_Z = -1.5
FRAMES = 8
TINY_SCENES = ("plane-a", "plane-b")  # the tiny scenario's sequences; the fan-out tests use four


# the quick preset cut down to seconds per sequence of 24-40 frames at 64x48 on a shared CPU. test_e2e.py kills a
# worker mid-sequence once its progress shows: 30 tracking steps keep a run going for about 8 s after its first
# frames show (one step: about 1 s on an idle machine, which the test's polling missed once at 10 steps)
TINY_ENGINE = [
    "mapping.first_iters=5",
    "mapping.iters=1",
    "tracking.iters=30",
    "heldout_frames=1",
    "tracking.pixels=64",
    "tracking.edge_px=2",
    "mapping.pixels=128",
    "mapping.first_pixels=128",
    "sampling.free_samples=8",
    "sampling.surface_samples=4",
    "mesh_voxel_m=0.1",
    "field.fine_cell_m=0.2",
    "device=cpu",
]


def tiny_poses(frames: int = FRAMES) -> np.ndarray:
    """OpenGL c2w: identity rotation (looking along -z), sliding 2 cm per frame along x."""
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 3] = 0.02 * np.arange(frames)
    return poses


def _render(c2w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dirs = TINY.camera_directions()  # z = -1, so depth along the ray is the z-depth
    depth = np.full((TINY.height, TINY.width), -PLANE_Z, np.float32)
    x = c2w[0, 3] + dirs[..., 0] * depth
    y = c2w[1, 3] + dirs[..., 1] * depth
    rgb = np.stack([0.5 + 0.4 * np.sin(9 * x), 0.5 + 0.4 * np.cos(7 * y), 0.5 + 0.4 * np.sin(5 * (x + y))], -1)
    return rgb.astype(np.float32), depth


def write_tiny_dataset(root: Path, frames: int = FRAMES, scenes: tuple[str, ...] = TINY_SCENES) -> Path:
    """One sequence per scene (plane-a and plane-b by default), the same views of the plane, with their exact
    ground-truth mesh (the plane stays in view for up to 40 frames)."""
    root.mkdir(parents=True, exist_ok=True)
    plane = trimesh.creation.box(extents=(4.0, 3.0, 0.01))
    plane.apply_translation((0.1, 0.0, PLANE_Z - 0.005))
    plane = plane.subdivide().subdivide().subdivide()
    mesh_path = root / "plane.ply"
    plane.export(mesh_path)
    poses = tiny_poses(frames)
    images = [_render(c2w) for c2w in poses]
    for scene in scenes:
        write_replica(root, scene, [i[0] for i in images], [i[1] for i in images], poses, TINY, mesh_path=mesh_path)
    return root


def tiny_manifest(path: Path, scenes: tuple[str, ...] = TINY_SCENES) -> Path:
    """An extra scenario manifest: scenario "tiny" on dataset "tiny" with the lab layout; the cameras see part of
    the plane, so reconstructions are scored with the symmetric protocol (both meshes culled). Its tracks: quick
    (the default), "tiny" (the quick preset cut down by TINY_ENGINE: real runs of that protocol name it and are
    official) and paper."""
    path.write_text(
        json.dumps(
            {
                "tracks": {"tiny": {"preset": "quick", "overrides": TINY_ENGINE}},
                "scenarios": [
                    {
                        "slug": "tiny",
                        "title": "Tiny analytic plane",
                        "layout": "lab",
                        "dataset": "tiny",
                        "protocol": "symmetric",
                        "tracks": ["quick", "tiny", "paper"],
                        "default_track": "quick",
                        "sequences": [{"slug": scene, "path": scene} for scene in scenes],
                    }
                ],
            }
        )
    )
    return path


def make_settings(data_dir: Path, scenes: tuple[str, ...] = TINY_SCENES, **overrides) -> Settings:
    data_dir.mkdir(parents=True, exist_ok=True)
    values = dict(
        data_dir=data_dir,
        token_secret="test-secret",
        scenarios_file=tiny_manifest(data_dir / "extra.json", scenes),
        # no per-user limits unless a test sets them (tests/service/test_quotas.py)
        max_active_runs=0,
        max_runs_per_day=0,
        max_writes_per_minute=0,
        heartbeat_s=0.5,
        lease_s=3.0,
        sweep_interval_s=0.5,
        requeue_after_s=60.0,
    )
    return Settings(**{**values, **overrides})


class Api:
    """A TestClient on the app plus tokens (users "tester" and, admin, "admin") and direct database access for
    row-count checks."""

    def __init__(self, settings: Settings) -> None:
        from fastapi.testclient import TestClient

        from server.app import create_app
        from server.db import session_scope
        from server.security import create_token, create_user

        self.app = create_app(settings)
        self.services = self.app.state.services
        self.client = TestClient(self.app)
        from sqlalchemy import select

        from server import models

        def user(s, name: str, is_admin: bool = False) -> models.User:
            # a second Api on the same database (another app's settings) gets new tokens of the same users
            found = s.scalar(select(models.User).where(models.User.name == name))
            return found if found is not None else create_user(s, name, is_admin=is_admin)

        with session_scope(self.services.factory) as s:
            self.token = create_token(s, self.services.secret_key, user(s, "tester"))[1]
            admin = user(s, "admin", is_admin=True)
            self.admin_token = create_token(s, self.services.secret_key, admin, scopes=["submit", "admin"])[1]
        self.auth = {"Authorization": f"Bearer {self.token}"}
        self.admin = {"Authorization": f"Bearer {self.admin_token}"}

    def counts(self) -> dict[str, int]:
        from sqlalchemy import func, select

        from server import models
        from server.db import session_scope

        tables = (
            models.Submission,
            models.Run,
            models.SequenceResult,
            models.Artifact,
            models.SubmissionFile,
            models.Dataset,
        )
        with session_scope(self.services.factory) as s:
            return {t.__tablename__: s.scalar(select(func.count()).select_from(t)) for t in tables}

    def register_tiny(self, root: Path) -> None:
        resp = self.client.post("/api/v1/datasets", json={"name": "tiny", "root": str(root)}, headers=self.admin)
        assert resp.status_code == 201, resp.text

    def queue_tiny_run(self, root: Path, **body) -> int:
        """Register the tiny dataset and submit a quick-preset engine run on it (`body` adds or replaces keys);
        the new run's id."""
        self.register_tiny(root)
        resp = self.client.post(
            "/api/v1/runs", json={"method_name": "m", "scenario": "tiny", "preset": "quick", **body}, headers=self.auth
        )
        assert resp.status_code == 202, resp.text
        return resp.json()["id"]


def finish_with_results(api: Api, run_id: int, values: dict[str, float]) -> None:
    """Store what a worker would for a run: a succeeded result with `values` on each of its sequences (board
    tests need finished runs, not the engine's numbers), then the run's status succeeded."""
    from engine.results import SequenceStatus, SequenceSummary
    from server import models
    from server.db import session_scope, utcnow

    with session_scope(api.services.factory) as s:
        run = s.get(models.Run, run_id)
        assert run is not None
        by_slug = {q.slug: q for q in run.submission.scenario.sequences}
        for slug in run.submission.sequence_slugs:
            summary = SequenceSummary(sequence=slug, status=SequenceStatus.SUCCEEDED, protocol="symmetric", **values)
            run.results.append(models.SequenceResult(sequence=by_slug[slug], status=summary.status, metrics=summary))
        run.status, run.started_at, run.finished_at = "succeeded", utcnow(), utcnow()


@contextmanager
def fresh_redis() -> Iterator[str]:
    """This process's Redis database (REDIS_URL), emptied before and after. Fails (not skips) without Redis."""
    import redis

    client = redis.Redis.from_url(REDIS_URL)
    client.flushdb()
    try:
        yield REDIS_URL
    finally:
        client.flushdb()
        client.close()
