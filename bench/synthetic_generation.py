"""Wall and CPU time of `generate_scene` for both kinds (default: 100 frames at 320x240).

.venv/bin/python bench/synthetic_generation.py [--frames 100] [--size 320x240] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from engine.data.synthetic import generate_scene


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--size", default="320x240")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        for kind, fmt in (("lab", "replica"), ("practical", "neuralrgbd")):
            load = os.getloadavg()[0]
            wall, cpu = time.perf_counter(), time.process_time()
            generate_scene(Path(tmp) / kind, kind, args.frames, width, height, args.seed, fmt, progress=False)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            print(
                f"{kind:9s} {fmt:10s} {args.frames} frames {width}x{height}: wall {wall:6.1f} s, "
                f"CPU {cpu:6.1f} s (all threads), load average before {load:.1f} on {os.cpu_count()} cores"
            )


if __name__ == "__main__":
    main()
