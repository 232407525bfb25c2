"""Where a number came from: the code, the libraries and the machine that produced a sequence's result.

Stored with every sequence result (metrics.json, the service's database), so timing columns can be
grouped by hardware and a run can be traced after a metric changes.
"""

from __future__ import annotations

import platform
import socket
import subprocess
from functools import cache
from importlib import metadata
from pathlib import Path

from pydantic import BaseModel, ConfigDict

UNKNOWN = "unknown"
_PACKAGE_DIR = Path(__file__).resolve().parent


class Provenance(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    engine_version: str
    git_commit: str  # the checkout's HEAD (with "+dirty" for uncommitted changes), "unknown" outside one
    python: str
    torch: str
    open3d: str
    numpy: str
    device: str  # "cpu" or the CUDA device's name
    cpu_model: str
    threads: int  # torch intra-op threads the run used
    host: str
    # plugin key -> version of the F and G from other packages the run used (engine.plugins.provenance),
    # e.g. {"field:kplanes": "0.1.0"}; empty for the built-ins alone
    plugins: dict[str, str] = {}

    def hardware(self) -> str:
        return hardware_label(self.device, self.cpu_model, self.threads)

    def plugins_label(self) -> str | None:
        """The plugins and versions in one sorted line, "field:kplanes 0.1.0, renderer:occupancy 0.2.0" (what a
        board row groups and shows); None for the built-ins alone."""
        return ", ".join(f"{key} {self.plugins[key]}" for key in sorted(self.plugins)) or None


def hardware_label(device: str, cpu_model: str, threads: int) -> str:
    """One label for grouping timings: the device, or the CPU model and thread count (the boards read it
    from stored summaries without building a Provenance)."""
    return device if device != "cpu" else f"{cpu_model} ({threads} threads)"


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return UNKNOWN


@cache
def _git_commit() -> str:
    """HEAD of the checkout this package runs from; "unknown" for an installed copy or without git."""
    try:
        inside = subprocess.run(
            ["git", "-C", str(_PACKAGE_DIR), "rev-parse", "--show-toplevel"], capture_output=True, text=True, timeout=5
        )
        if inside.returncode != 0 or Path(inside.stdout.strip()) != _PACKAGE_DIR.parent:
            return UNKNOWN  # not this project's own checkout (e.g. site-packages inside another repository)
        head = subprocess.run(
            ["git", "-C", str(_PACKAGE_DIR), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        dirty = subprocess.run(
            ["git", "-C", str(_PACKAGE_DIR), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return UNKNOWN
    if head.returncode != 0:
        return UNKNOWN
    return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


@cache
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or UNKNOWN


def collect(device_name: str, threads: int, plugins: dict[str, str] | None = None) -> Provenance:
    """The provenance of a result computed now, in this process, on `device_name` with `threads` threads,
    with the versions of the `plugins` it used."""
    return Provenance(
        engine_version=_version("nerfslam-bench"),
        git_commit=_git_commit(),
        python=platform.python_version(),
        torch=_version("torch"),
        open3d=_version("open3d"),
        numpy=_version("numpy"),
        device=device_name,
        cpu_model=cpu_model(),
        threads=threads,
        host=socket.gethostname(),
        plugins=plugins or {},
    )
