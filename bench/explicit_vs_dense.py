"""The explicit hybrid encoding beside the dense grid, both mapping the synthetic lab sequence with GT poses.

Both systems run in mapping mode (poses.source gt, tracking off) on the same generated sequence; each
mesh is scored by engine.metrics.evaluate.score (culled like the ground truth, ICP, 200 k samples).
Mapping time per input frame = the summed wall time of all mapping work after frame 0 divided by the
frames after frame 0 (the explicit system maps every frame, the dense grid every 5th); the first frame's
fit is printed apart. Model size = every optimised tensor. Prints numbers, asserts nothing; the explicit
system's target is Acc under 3 cm.

    .venv/bin/python bench/explicit_vs_dense.py [--frames 30] [--size 160x120] [--workdir DIR]
        [--explicit-set KEY=VALUE ...] [--dense-set KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from engine.config import load_config
from engine.data import open_sequence
from engine.data.synthetic import generate_scene
from engine.metrics.evaluate import score
from engine.mesh import Mesh
from engine.slam.loop import run_sequence

# CPU-sized settings; everything else is the reference implementation's (explicit: its ScanNet config,
# T = 5 cm; dense: the paper's protocol)
EXPLICIT = [
    "field.type=explicit", "truncation_m=0.05", "mapping.rays=1024",
    "field.min_points=2",  # at 160 x 120 a 10 cm voxel 3 m away holds ~7 depth points (Replica: ~400)
]  # fmt: skip
DENSE = ["field.type=dense", "mapping.first_iters=200", "mapping.first_pixels=1024", "mapping.pixels=1024"]


def run(label: str, overrides: list[str], sequence, frames: int) -> dict:
    config = load_config("paper", None, ["poses.source=gt", f"max_frames={frames}", *overrides])
    start = time.perf_counter()
    result = run_sequence(config, sequence)
    wall = time.perf_counter() - start
    mesh = None if result.mesh is None else _trimesh(result.mesh)
    metrics = score(sequence, result.trajectory, result.frame_indices, mesh).metrics
    after_first = result.mapping_ms[1:] if config.field.type == "explicit" else result.mapping_ms
    first_s = result.mapping_ms[0] / 1000 if config.field.type == "explicit" else _init_seconds(result.log)
    return {
        "label": label,
        "status": result.status,
        "frames": len(result.frame_indices),
        "per_frame_ms": sum(after_first) / max(len(result.frame_indices) - 1, 1),
        "per_call_ms": float(np.mean(after_first)) if after_first else float("nan"),
        "first_s": first_s,
        "model_mb": result.model_mb,
        "wall_s": wall,
        "heldout_psnr": result.heldout.get("psnr", float("nan")),
        "heldout_depth_l1_cm": result.heldout.get("depth_l1_cm", float("nan")),
        **metrics,
    }


def _trimesh(mesh: Mesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)


def _init_seconds(log: list[str]) -> float:
    """The loop logs 'initialisation: N steps in S s'."""
    line = next(line for line in log if line.startswith("initialisation:"))
    return float(line.rsplit(" in ", 1)[1].split()[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--size", default="160x120", help="WIDTHxHEIGHT of the generated sequence")
    parser.add_argument("--workdir", type=Path, help="keep the generated sequence here (default: a temporary folder)")
    parser.add_argument("--explicit-set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--dense-set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        root = args.workdir or Path(tmp)
        folder = root / "synth_lab_0"
        if not folder.exists():
            generate_scene(root, "lab", args.frames, width, height, 0, "replica", progress=False)
        sequence = open_sequence(folder)
        print(f"{sequence.name}: {min(len(sequence), args.frames)} frames at {width}x{height}, GT poses")
        rows = [
            run("explicit hybrid", [*EXPLICIT, *args.explicit_set], sequence, args.frames),
            run("dense grid", [*DENSE, *args.dense_set], sequence, args.frames),
        ]
    print(f"explicit overrides: {EXPLICIT + args.explicit_set}")
    print(f"dense overrides:    {DENSE + args.dense_set}")
    columns = [
        ("system", "label", "{}"), ("status", "status", "{}"), ("map ms/frame", "per_frame_ms", "{:.0f}"),
        ("ms/call", "per_call_ms", "{:.0f}"), ("frame0 s", "first_s", "{:.1f}"), ("model MB", "model_mb", "{:.2f}"),
        ("Acc cm", "acc_cm", "{:.2f}"), ("Comp cm", "comp_cm", "{:.2f}"), ("Comp%", "comp_ratio", "{:.1f}"),
        ("PSNR*", "heldout_psnr", "{:.2f}"), ("DL1* cm", "heldout_depth_l1_cm", "{:.2f}"), ("wall s", "wall_s", "{:.0f}"),
    ]  # fmt: skip
    cells = [[fmt.format(row.get(key, float("nan"))) for _, key, fmt in columns] for row in rows]
    widths = [max(len(name), *(len(c[i]) for c in cells)) for i, (name, _, _) in enumerate(columns)]
    print("  ".join(name.rjust(w) for (name, _, _), w in zip(columns, widths)))
    for c in cells:
        print("  ".join(v.rjust(w) for v, w in zip(c, widths)))
    explicit, dense = rows
    print(
        f"ratio explicit / dense: mapping time per frame {explicit['per_frame_ms'] / dense['per_frame_ms']:.2f}, "
        f"model size {explicit['model_mb'] / dense['model_mb']:.2f}"
    )
    print("* held-out full-frame renders at the end")


if __name__ == "__main__":
    main()
