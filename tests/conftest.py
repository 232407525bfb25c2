"""Suite-wide settings.

torch runs single-threaded in the test process: the suite's tensors are tiny, and on a 2-core machine two torch
threads per process spin against the Celery worker and uvicorn subprocesses the service tests start, making small
ops an order of magnitude slower. Subprocesses (workers) choose their own thread count.
"""

import torch

torch.set_num_threads(1)
