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
