"""Suite-wide settings.

torch runs single-threaded in the test process: the suite's tensors are tiny, and on a 2-core machine two torch
threads per process spin against the Celery worker and uvicorn subprocesses the service tests start, making small
ops an order of magnitude slower. Subprocesses (workers) choose their own thread count.
"""

import pytest
import torch

torch.set_num_threads(1)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Files with a `slow` test first, the rest in collection order: `make test` hands whole files to the xdist
    workers in this order (`--dist loadfile --no-loadscope-reorder`), so the long end-to-end files start at once
    and the many short files even out the end, instead of one worker running the last long file alone."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)  # stable: each file's tests stay in order
