"""Per-operator wall times inside the engine's tracking or mapping, measured without torch.profiler.

On the AMD EPYC VM of docs/benchmarks.md ("Operator times"), torch.profiler gave
large operators self times several times what they take, inside a step or alone. This script wraps
every operator dispatched inside one stage in a TorchDispatchMode that reads `perf_counter` around it.
That adds a few microseconds per call and nothing per element, so the operator times add up to the
stage's wall time, less Python and autograd bookkeeping.

It runs one F (the labels of bench/engine_speed.py) at the `paper` preset on a generated lab loop for
`--frames` frames. The stage is tracking (every tracked frame) or mapping (every bundle adjustment). It
prints the stage's wall time, the sum of its operator times and count, and the operators with the most
total time, grouped by name, or by name and input shapes with --shapes. Its last line splits the wall per
call into the matrix products, the ReLUs (forward and backward) and the rest: the products and ReLUs are
the decoders' work, whose cost no change to the encodings or the loop removes (docs/benchmarks.md,
"Operator times").

    .venv/bin/python bench/operator_times.py --field Tri. --stage mapping [--frames 6] [--first-iters 20]
        [--shapes] [--top 25] [--threads 1] [--set key=value]
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode

# bench/ is not a package; the F labels and their field keys are engine_speed's
sys.path.insert(0, str(Path(__file__).resolve().parent))
from engine_speed import FIELDS

import engine.slam.implicit as implicit
import engine.slam.mapper as mapper
from engine.config import load_config
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.slam.loop import run_sequence

# operator names (str(func) minus the overload) whose time is the decoders' dense layers
PRODUCTS = ("aten.mm", "aten.addmm", "aten.bmm", "aten.linear", "mkldnn._linear_pointwise")
RELUS = ("aten.relu", "aten.relu_", "aten.threshold_backward")


class OperatorTimer(TorchDispatchMode):
    """Total seconds and calls per operator (and, with `shapes`, per input shapes) while `active`."""

    def __init__(self, shapes: bool) -> None:
        super().__init__()
        self.shapes = shapes
        self.active = False
        self.totals: dict[tuple, list] = collections.defaultdict(lambda: [0, 0.0])

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if not self.active:
            return func(*args, **(kwargs or {}))
        begin = time.perf_counter()
        out = func(*args, **(kwargs or {}))
        elapsed = time.perf_counter() - begin
        shapes = tuple(tuple(a.shape) for a in args if isinstance(a, torch.Tensor)) if self.shapes else ()
        entry = self.totals[(str(func), shapes)]
        entry[0] += 1
        entry[1] += elapsed
        return out


def timed_stage(timer: OperatorTimer, fn, walls: list[float]):
    """fn with the timer active during each call, and each call's wall time appended to walls."""

    def wrapped(*args, **kwargs):
        timer.active = True
        begin = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            walls.append(time.perf_counter() - begin)
            timer.active = False

    return wrapped


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--field", required=True, choices=list(FIELDS))
    parser.add_argument("--stage", required=True, choices=["tracking", "mapping"])
    parser.add_argument("--frames", type=int, default=6, help="frames processed (mapping every 5th)")
    parser.add_argument("--first-iters", type=int, default=20, help="map steps on the first frame (preset: 500)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--shapes", action="store_true", help="group by operator and input shapes")
    parser.add_argument("--top", type=int, default=25, help="operators listed")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    args = parser.parse_args()
    if args.frames < 2 or args.first_iters < 1 or args.threads < 1:
        parser.error("--frames must be at least 2; --first-iters and --threads at least 1")
    if args.stage == "mapping" and args.frames < 6:
        parser.error("--stage mapping needs --frames of at least 6 (the first bundle adjustment is at frame 5)")

    timer = OperatorTimer(args.shapes)
    walls: list[float] = []
    if args.stage == "tracking":
        implicit.track_frame = timed_stage(timer, implicit.track_frame, walls)
    else:
        mapper.Mapper.bundle_adjust = timed_stage(timer, mapper.Mapper.bundle_adjust, walls)
    overrides = [
        f"max_frames={args.frames}",
        f"mapping.first_iters={args.first_iters}",
        f"threads={args.threads}",
        "mesh_voxel_m=0.1",
        "heldout_frames=0",
        *(f"field.{k}={v}" for k, v in FIELDS[args.field].items()),
        *args.set,
    ]
    config = load_config("paper", overrides=overrides)
    with tempfile.TemporaryDirectory(prefix="operator_times_") as tmp:
        folder = generate_scene(Path(tmp), "lab", 200, 160, 120, 0, "replica", progress=False)
        with timer:
            result = run_sequence(config, open_sequence(Path(folder)))
    if result.status != "succeeded" or not walls:
        raise SystemExit(f"the run ended {result.status} with {len(walls)} {args.stage} calls: {result.error}")

    calls = sum(n for n, _ in timer.totals.values())
    operator_s = sum(s for _, s in timer.totals.values())
    print(
        f"{args.field} {args.stage}: {len(walls)} calls, {sum(walls):.2f} s wall, "
        f"{operator_s:.2f} s in {calls} operators ({operator_s / sum(walls):.0%} of the wall); paper preset, "
        f"{args.frames} frames, {args.threads} thread(s)"
    )
    print(f"{'calls':>7} {'total ms':>10} {'ms/call':>9}  operator")
    ranked = sorted(timer.totals.items(), key=lambda item: -item[1][1])
    for (name, shapes), (n, seconds) in ranked[: args.top]:
        print(f"{n:>7} {seconds * 1e3:>10.1f} {seconds / n * 1e3:>9.3f}  {name} {list(shapes) if shapes else ''}")

    def per_call_ms(names: tuple[str, ...]) -> float:
        seconds = sum(s for (name, _), (_, s) in timer.totals.items() if name.rsplit(".", 1)[0] in names)
        return seconds / len(walls) * 1e3

    wall_ms, products_ms, relus_ms = sum(walls) / len(walls) * 1e3, per_call_ms(PRODUCTS), per_call_ms(RELUS)
    print(
        f"per {args.stage} call: {wall_ms:.0f} ms wall = matrix products {products_ms:.0f} + ReLU forward and "
        f"backward {relus_ms:.0f} + the rest {wall_ms - products_ms - relus_ms:.0f}"
    )


if __name__ == "__main__":
    main()
