"""A newcomer's first commands, as README.md writes them: `nerfslam demo`, the token line it prints, then the
README's `nerfslam submit` against the demo's service, in real processes on 127.0.0.1.

The demo runs as `make demo` runs it (`nerfslam demo --workdir .demo`, its embedded service and worker), on a
small synthetic scenario of the same kind as demo-lab (8 frames at 64x48, one sequence) with the engine cut
down by `--set` (TINY_ENGINE), so that the demo's run and the README's two-run sweep finish in minutes on a
shared CPU; the README's submit line is run as written with only its scenario swapped and those `--set` flags
added. Also: the operator's commands of the home page and README (`users create` / `tokens create` with
`--data-dir`) make a token the demo's service accepts.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from tests.support.service import TINY_ENGINE

REPO = Path(__file__).resolve().parents[2]
SCENARIO = "demo-mini"
# its one track is the cut-down protocol the demo and the sweep run (docs/protocol.md, "Tracks"), so they rank
MANIFEST = f"""{{"tracks": {{"mini": {{"preset": "quick", "overrides": {json.dumps(TINY_ENGINE)}}}}},
"scenarios": [{{
  "slug": "{SCENARIO}", "title": "Demo mini", "layout": "lab", "dataset": "{SCENARIO}", "protocol": "symmetric",
  "synthetic": {{"kind": "lab", "frames": 8, "width": 64, "height": 48, "format": "replica"}},
  "tracks": ["mini"], "default_track": "mini",
  "sequences": [{{"slug": "room-a", "path": "room-a", "seed": 1}}]
}}]}}"""
ENGINE = [arg for item in TINY_ENGINE for arg in ("--set", item)]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _readme_block(title: str) -> list[str]:
    """The command lines (comments dropped) of the first fenced block after the README's heading `title`."""
    text = (REPO / "README.md").read_text()
    after = text[text.index(f"### {title}\n") :]
    block = after.split("```\n", 2)[1]
    return [line.split("#", 1)[0].strip() for line in block.splitlines() if line.split("#", 1)[0].strip()]


def _clean_env(tmp_path: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NERFSLAM_")}
    manifest = tmp_path / "extra.json"
    manifest.write_text(MANIFEST)
    env["NERFSLAM_SCENARIOS_FILE"] = str(manifest)
    return env


def _nerfslam(args: list[str], env: dict[str, str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "engine.cli", *args], env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout
    )


class Demo:
    """`nerfslam demo` in its own process; its output lines as they come."""

    def __init__(self, workdir: Path, port: int, env: dict[str, str]) -> None:
        command = ["demo", "--workdir", ".demo", "--port", str(port), "--scenario", SCENARIO, "--workers", "1"]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "engine.cli", *command, *ENGINE],
            cwd=workdir,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not any(text in line for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"the demo did not print {text!r}; its output:\n" + "\n".join(self.lines))
            time.sleep(0.5)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.reader.join(10)


@pytest.mark.slow
def test_demo_then_its_token_then_the_readme_submit(tmp_path: Path):
    env = _clean_env(tmp_path)
    port = _free_port()
    demo = Demo(tmp_path, port, env)
    try:
        demo.wait_for("serving until Ctrl-C", timeout_s=900)
        output = "\n".join(demo.lines)
        # the demo's own lines, not Celery's banners nor its warning about running as root
        assert "celery@" not in output and "SecurityWarning" not in output and "[tasks]" not in output
        assert f"leaderboard of {SCENARIO}:" in output
        assert (tmp_path / ".demo" / "worker.log").stat().st_size > 0  # where the workers' output went
        exports = [line.strip() for line in demo.lines if line.strip().startswith("export NERFSLAM_URL=")]
        assert len(exports) == 1, output
        readme = _readme_block("Against the demo")
        assert readme[0].startswith("export NERFSLAM_URL=http://127.0.0.1:8000 NERFSLAM_TOKEN=nsb_")
        # the demo's line is the README's, with this test's port and the real token
        words = shlex.split(exports[0])
        assert words[0] == "export" and [w.split("=", 1)[0] for w in words[1:]] == ["NERFSLAM_URL", "NERFSLAM_TOKEN"]
        shell_env = dict(w.split("=", 1) for w in words[1:])
        assert shell_env["NERFSLAM_URL"] == f"http://127.0.0.1:{port}"
        assert re.fullmatch(r"nsb_\S+", shell_env["NERFSLAM_TOKEN"])

        submit = shlex.split(readme[1])
        assert submit[0] == ".venv/bin/nerfslam" and submit[1] == "submit"
        assert f"nerfslam submit {shlex.join(submit[2:])}".replace("demo-lab", SCENARIO) in output  # demo's example
        args = [SCENARIO if a == "demo-lab" else a for a in submit[1:]] + ENGINE
        done = _nerfslam(args, {**env, **shell_env}, tmp_path)
        assert done.returncode == 0, done.stdout + done.stderr
        assert f"board of {SCENARIO} (mini track):" in done.stdout
        assert "sweep (field.type=dense)" in done.stdout and "sweep (field.type=triplane)" in done.stdout
        board = httpx.get(f"http://127.0.0.1:{port}/api/v1/leaderboards/{SCENARIO}", timeout=30).json()
        # the demo's run and the sweep's two; the demo's Dense and the sweep's are one config: one row of two
        assert sum(row["n"] for row in board["rows"]) == 3 and board["unofficial_total"] == 0

        # an operator's token, made as the home page and README say, in the demo's data directory, works too
        data = ["--data-dir", ".demo"]
        made = _nerfslam(["users", "create", "alice", *data], env, tmp_path)
        assert made.returncode == 0, made.stderr
        assert f"database: sqlite:///{(tmp_path / '.demo' / 'nerfslam.sqlite').resolve()}" in made.stdout
        assert "nerfslam tokens create --user alice --data-dir .demo" in made.stdout
        token = _nerfslam(["tokens", "create", "--user", "alice", "--name", "my-lab", *data], env, tmp_path)
        assert token.returncode == 0, token.stderr
        secret = token.stdout.strip().splitlines()[-1]
        me = httpx.get(
            f"http://127.0.0.1:{port}/api/v1/users/me", headers={"Authorization": f"Bearer {secret}"}, timeout=30
        )
        assert me.status_code == 200 and me.json()["name"] == "alice"
        # the same command without --data-dir writes ./data's database, and says so
        elsewhere = _nerfslam(["users", "create", "bob"], env, tmp_path)
        assert f"database: sqlite:///{(tmp_path / 'data' / 'nerfslam.sqlite').resolve()}" in elsewhere.stdout
    finally:
        demo.stop()
