"""What loads no torch or open3d (docs/architecture.md "Dependencies point down"): the API's artifact store, and
the command line up to a parsed command, so `nerfslam --help`, `submit`, `results`, `users` and `tokens` start
without them. Each check runs in a fresh interpreter, since this one has imported them already."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "open3d", "trimesh", "scipy", "skimage")


def _loaded_after(code: str) -> list[str]:
    """The HEAVY modules present in sys.modules after running `code` in a fresh interpreter."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_the_artifact_store_loads_no_torch():
    assert _loaded_after("import server.storage") == []


def test_the_probe_sees_a_heavy_import():
    assert _loaded_after("import engine.pipeline") == ["open3d", "scipy", "torch", "trimesh"]


NOWHERE = "http://127.0.0.1:9"  # the discard port: nothing listens, the client's first request fails


def test_the_command_line_parser_loads_no_torch():
    assert _loaded_after("import engine.cli\nengine.cli.build_parser()") == []


@pytest.mark.parametrize(
    ("argv", "status"),
    [
        (["submit", "--name", "m", "--scenario", "demo-lab", "--preset", "quick", "--url", NOWHERE, "--token", "t"], 3),
        (["results", "7", "--out", "unused", "--url", NOWHERE], 3),
        (["users", "list"], 0),
        (["tokens", "list"], 0),
    ],
    ids=["submit", "results", "users", "tokens"],
)
def test_the_service_commands_run_without_torch(argv: list[str], status: int, tmp_path: Path, monkeypatch):
    # users and tokens read an empty database of their own (migrated first); submit and results stop at their
    # first request (3: the service is unreachable, client/rest.py)
    monkeypatch.setenv("NERFSLAM_DATA_DIR", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    if argv[0] in ("users", "tokens"):
        from server.db import upgrade_database
        from server.settings import Settings

        upgrade_database(Settings(data_dir=tmp_path).resolved_database_url)
    code = f"import engine.cli\nstatus = engine.cli.main({argv!r})\nassert status == {status}, status"
    assert _loaded_after(code) == []
