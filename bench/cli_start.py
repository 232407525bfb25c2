"""Start time of the `nerfslam` commands that run no engine: wall seconds from launch to exit.

Each command runs `--repeats` times (default 5) as its own process through the installed console script, and
the script prints the fastest and the median wall time per command, and the same for `import torch` alone (what
these commands no longer load) for scale. The commands do as little as they can without a service:
`users list` and `tokens list` read an empty database in a temporary data folder (migrated once, before the
timing); `submit` stops at its first request to a port where no service listens; `results` likewise.

    .venv/bin/python bench/cli_start.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
NOWHERE = "http://127.0.0.1:9"  # the discard port: connection refused at once

COMMANDS: dict[str, list[str]] = {
    "--help": ["--help"],
    "submit": [
        "submit",
        "--name",
        "bench",
        "--scenario",
        "demo-lab",
        "--preset",
        "quick",
        "--url",
        NOWHERE,
        "--token",
        "t",
    ],
    "results": ["results", "1", "--out", "unused", "--url", NOWHERE],
    "users list": ["users", "list"],
    "tokens list": ["tokens", "list"],
}


def _timed(argv: list[str], env: dict[str, str]) -> float:
    start = time.perf_counter()
    subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as data_dir:
        env = {**os.environ, "NERFSLAM_DATA_DIR": data_dir}
        nerfslam = str(BIN / "nerfslam")
        subprocess.run([nerfslam, "db", "upgrade"], env=env, stdout=subprocess.DEVNULL, check=True)
        rows = {name: [nerfslam, *argv] for name, argv in COMMANDS.items()}
        rows["python -c 'import torch'"] = [sys.executable, "-c", "import torch"]
        print(
            f"{'command':<28} {'min s':>7} {'median s':>9}   ({args.repeats} runs each, load {os.getloadavg()[0]:.1f})"
        )
        for name, argv in rows.items():
            times = [_timed(argv, env) for _ in range(args.repeats)]
            print(f"{name:<28} {min(times):>7.2f} {statistics.median(times):>9.2f}")


if __name__ == "__main__":
    main()
