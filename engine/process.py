"""The process an engine run lives in: the cores it may use and how its torch threads and heap are set up.

No torch at import: the service (server/embedded.py, worker/celery_app.py) sizes its workers with
default_threads before any engine run is loaded.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
from pathlib import Path


def default_threads(cgroup: Path = Path("/sys/fs/cgroup")) -> int:
    """The cores this process may use: its CPU affinity, capped by its cgroup's CPU quota (a container's
    `cpus` limit, which the affinity does not show; 1.5 cores gives 2); else os.cpu_count()."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    quota = _cgroup_cpu_quota(cgroup)
    return cores if quota is None else max(1, min(cores, math.ceil(quota)))


def _cgroup_cpu_quota(root: Path) -> float | None:
    """The CPU quota of this process's cgroup in cores (cgroup v2 cpu.max, else v1 cfs), None if unlimited."""
    try:
        v2 = root / "cpu.max"
        if v2.exists():
            quota, period = v2.read_text().split()
            return None if quota == "max" else int(quota) / int(period)
        v1 = root / "cpu" / "cpu.cfs_quota_us"
        if v1.exists():
            quota_us = int(v1.read_text())
            return None if quota_us <= 0 else quota_us / int((root / "cpu" / "cpu.cfs_period_us").read_text())
    except (OSError, ValueError):
        return None
    return None


def configure_process(threads: int | None) -> None:
    """Set up the process for a run: torch's CPU threads (`threads` config key; None = default_threads())
    and, under glibc, a heap that keeps freed memory for reuse.

    Every iteration allocates and frees the same tens of MB of activations; glibc returns blocks above
    its mmap threshold to the OS at once, so each new one is page-faulted and zeroed again (a large share
    of a CPU step, docs/benchmarks.md). Serving them from the heap and never trimming it reuses the pages;
    the process's resident size then stays at its peak until it exits. Device-agnostic: on CUDA only the
    host-side threads and allocations are affected.
    """
    import torch  # here: the service's processes ask default_threads without loading torch

    torch.set_num_threads(threads if threads is not None else default_threads())
    if sys.platform.startswith("linux"):
        _keep_heap()


_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_MAX = -1, -2, -4  # mallopt parameters (glibc malloc.h)


def _keep_heap() -> None:
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (e.g. musl): keep its defaults
        return
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    mallopt(_M_MMAP_MAX, 0)  # no per-block mmap: large blocks come from the heap and are reused
    mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)  # never hand the top of the heap back
    mallopt(_M_TOP_PAD, 64 * 2**20)  # grow the heap in 64 MiB steps
