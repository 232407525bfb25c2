"""What every SLAM system runs on: the device, seeding, a clock that counts queued device work, memory."""

from __future__ import annotations

import math
import random
import resource
import time
from dataclasses import dataclass

import numpy as np
import torch

from engine.errors import UserError


def resolve_device(name: str) -> torch.device:
    """torch device for the config's device key; 'cuda' without CUDA is a user error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("device: 'cuda' was asked for but torch sees no CUDA device; use auto or cpu")
    return torch.device(name)


def device_name(device: torch.device) -> str:
    """'cpu', or the CUDA device's product name (for provenance and grouping timings by hardware)."""
    return torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"


def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (the field's initial parameters come from torch's global generator)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


@dataclass
class Clock:
    """Wall-clock seconds that count the device's queued work (CUDA kernels run asynchronously)."""

    device: torch.device

    def now(self) -> float:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)  # kernels are asynchronous: wait before reading the clock
        return time.perf_counter()


def finite_mean(values: list[float]) -> float:
    """Mean of the finite values; NaN when there are none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def peak_memory_mb(device: torch.device) -> float:
    """CUDA: peak allocated by torch during the run; CPU: the process's peak resident set size."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 1024**2
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB
