"""bench/gpu_check.sh: valid shell, and bad options are refused before anything is installed or run."""

import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "bench" / "gpu_check.sh"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(SCRIPT), *args], capture_output=True, text=True, timeout=60)


def test_the_script_parses():
    assert subprocess.run(["bash", "-n", str(SCRIPT)], capture_output=True).returncode == 0


def test_bad_options_fail_with_a_message_before_any_install():
    bad_device = run("--device", "tpu", "--python", "/nonexistent/python")
    assert bad_device.returncode == 2 and "--device must be cuda or cpu" in bad_device.stderr
    unknown = run("--fast")
    assert unknown.returncode == 2 and "unknown option --fast" in unknown.stderr


def test_help_lists_the_cpu_mode():
    out = run("--help")
    assert out.returncode == 0 and "--device cpu" in out.stdout and "--tiny" in out.stdout


def test_engine_speed_runs_this_engine_on_the_cpu():
    """The script gpu_check.sh times with: its child process runs today's engine and prints a finite row
    (a config refactor once broke the child while every test above still passed)."""
    import math
    import os
    import sys

    root = SCRIPT.parents[1]
    out = subprocess.run(
        [sys.executable, str(root / "bench" / "engine_speed.py"), "--fields", "Dense", "--frames", "3",
         "--loop-frames", "20", "--first-iters", "2", "--width", "64", "--height", "48", "--threads", "1",
         "--device", "cpu"],
        capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(root)},
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    (row,) = [line.split() for line in out.stdout.splitlines() if line.startswith("Dense ")]
    engine, first_s, track_ms, _map_ms, peak_mb, ate_cm, _wall = row[1:]
    assert engine == "new"
    assert all(math.isfinite(float(v)) and float(v) > 0 for v in (first_s, track_ms, peak_mb))
    assert 0 <= float(ate_cm) < 10  # 3 frames of a 20-frame loop: a tracked trajectory, not a lost one
