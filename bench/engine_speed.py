"""Engine speed per F at the `paper` preset, optionally side by side with the engine of another git revision.

Generates one synthetic lab loop (200 frames at 160x120, of which the runs process the first `--frames`,
default 11; the per-ray work does not depend on the image size, the preset fixes the rays: 1024 per
tracking step, 2048 + current-frame rays per mapping step, 20 steps each) and runs the SLAM loop
(`run_sequence`) on it once per F, each run in a fresh
subprocess with PYTHONPATH pointing at the engine under test. With `--against REV` the engine of REV is
extracted with `git archive` into a temporary folder and run on the same sequence, with the same config
and thread count, right before this tree's engine for each F, so load on the machine hits both alike.

Per F and engine it prints: the first frame's map fit (s, `--first-iters` steps instead of the preset's
500, to bound the run time), tracking ms per frame (mean over the tracked frames), mapping ms per call
(mean over the calls: frames 5 and 10 by default), peak memory (CPU: the subprocess's peak RSS; CUDA:
torch's peak allocation), the ATE (cm) of the final trajectory, and the ratios old / new. The mesh is
extracted at 10 cm and no held-out frames are rendered: neither is timed here.

Run time on a 2-core CPU: the grid F take well under a minute each for both engines; the pure MLP at
the paper's 4 x 256 takes several minutes alone (`--fields` picks F; `--frames 6` halves it).

    .venv/bin/python bench/engine_speed.py --against eb9fd3e [--fields Dense Tri.] [--threads 2]
        [--frames 11] [--first-iters 50] [--device cpu|cuda|auto] [--set mapping.optimizer=adam]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# F as the leaderboard labels them (engine/presets.py), repeated here so the parent process need not
# import either engine; the explicit field is a mapping-only system without tracking and is not timed.
FIELDS: dict[str, dict] = {
    "MLP": {"type": "mlp", "structure": "coupled"},
    "Dense": {"type": "dense", "structure": "coupled_base"},
    "Sparse": {"type": "hash", "structure": "decoupled"},
    "Tri.": {"type": "triplane", "structure": "decoupled"},
    "Fact.": {"type": "factorisation", "structure": "decoupled"},
    "Dense+Tri": {"type": "dense+tri"},
    "Hash+Tri": {"type": "hash+tri"},
}


def child(args: argparse.Namespace) -> None:
    """Run one F with whatever engine is first on sys.path; print one JSON line of measurements."""
    import numpy as np
    import torch

    from engine.config import ExperimentConfig, load_config
    from engine.data import open_sequence
    from engine.slam.loop import run_sequence

    try:  # the one scoring entry point; an engine of a revision before it is scored by its ATE, the same number
        from engine.metrics.evaluate import score
    except ImportError:
        score = None

    torch.set_num_threads(args.threads)
    field = FIELDS[args.field]
    overrides = [
        f"device={args.device}",
        f"max_frames={args.frames}",
        f"mapping.first_iters={args.first_iters}",
        "mesh_voxel_m=0.1",
        "heldout_frames=0",
        *(f"field.{k}={v}" for k, v in field.items()),
        *args.set,
    ]
    # engines before the `threads` key set threads via torch only; today's config is a union of the systems'
    # models (implicit, explicit), each with the key
    models = typing.get_args(ExperimentConfig) or (ExperimentConfig,)
    if all("threads" in model.model_fields for model in models):
        overrides.append(f"threads={args.threads}")
    config = load_config("paper", overrides=overrides)
    sequence = open_sequence(Path(args.sequence))
    result = run_sequence(config, sequence)
    init_s = math.nan
    for line in result.log:
        if line.startswith("initialisation:"):
            init_s = float(line.split(" in ")[1].split()[0])
    frames = result.frame_indices
    ate_cm = math.nan
    if result.status == "succeeded" and score is not None:
        ate_cm = score(sequence, result.trajectory, frames, None).metrics.get("ate_cm", math.nan)
    elif result.status == "succeeded":
        from engine.metrics.trajectory import ate

        ate_cm = ate(result.trajectory, sequence.gt_poses[frames]).rmse_cm
    print(
        json.dumps(
            {
                "status": result.status,
                "first_frame_s": init_s,
                "tracking_ms": float(np.mean(result.tracking_ms)) if result.tracking_ms else math.nan,
                "mapping_ms": float(np.mean(result.mapping_ms)) if result.mapping_ms else math.nan,
                "mapping_calls": len(result.mapping_ms),
                "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,  # Linux reports KiB
                "device_peak_mb": result.peak_memory_mb,  # CUDA: torch's peak allocation; CPU: the same RSS
                "ate_cm": ate_cm,
                "threads": torch.get_num_threads(),
                "device": "cuda" if torch.cuda.is_available() and args.device != "cpu" else "cpu",
            }
        )
    )


def extract_revision(rev: str, into: Path) -> Path:
    """The engine package of git revision `rev`, extracted under `into`; returns the PYTHONPATH root."""
    sha = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    root = into / f"engine-{sha[:10]}"
    root.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", sha, "engine"], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive.stdout, check=True)
    return root


def run_child(root: Path, label: str, sequence: Path, args: argparse.Namespace, extra: list[str]) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        "--field",
        label,
        "--sequence",
        str(sequence),
        "--threads",
        str(args.threads),
        "--frames",
        str(args.frames),
        "--first-iters",
        str(args.first_iters),
        "--device",
        args.device,
    ]
    for item in extra:
        cmd += ["--set", item]
    env = {**os.environ, "PYTHONPATH": str(root)}
    begin = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=root)
    if proc.returncode != 0:
        raise SystemExit(f"{label} with the engine at {root} failed:\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["wall_s"] = time.perf_counter() - begin
    return out


def _ratio(old: float, new: float) -> str:
    return f"{old / new:.2f}x" if new > 0 and math.isfinite(old) and math.isfinite(new) else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", metavar="REV", help="also run the engine of this git revision (e.g. eb9fd3e)")
    parser.add_argument("--fields", nargs="*", choices=list(FIELDS), help="F to run (default: all)")
    parser.add_argument("--frames", type=int, default=11, help="frames processed (mapping every 5th)")
    parser.add_argument("--loop-frames", type=int, default=200, help="frames of the generated loop (its camera speed)")
    parser.add_argument("--first-iters", type=int, default=50, help="map steps on the first frame (preset: 500)")
    parser.add_argument("--width", type=int, default=160)
    parser.add_argument("--height", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0, help="seed of the generated room")
    parser.add_argument(
        "--threads", type=int, default=None, help="torch threads of every run (default: the cores this process may use)"
    )
    parser.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override for this tree's engine only (e.g. mapping.optimizer=adam)",
    )
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--field", help=argparse.SUPPRESS)
    parser.add_argument("--sequence", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.threads is None:
        args.threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if args.child:
        child(args)
        return
    if not 2 <= args.frames <= args.loop_frames or args.first_iters < 1 or args.threads < 1:
        parser.error("--frames must lie in [2, --loop-frames]; --first-iters and --threads must be at least 1")

    with tempfile.TemporaryDirectory(prefix="engine_speed_") as tmp:
        tmp_path = Path(tmp)
        engines = [("new", REPO, args.set)]
        if args.against:
            engines.insert(0, ("old", extract_revision(args.against, tmp_path), []))
        gen = subprocess.run(
            [
                sys.executable,
                "-c",
                "import sys; from pathlib import Path; from engine.data.synthetic.generate import generate_scene; "
                "print(generate_scene(Path(sys.argv[1]), 'lab', int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), "
                "int(sys.argv[5]), 'replica', progress=False))",
                str(tmp_path / "data"),
                str(args.loop_frames),
                str(args.width),
                str(args.height),
                str(args.seed),
            ],
            env={**os.environ, "PYTHONPATH": str(REPO)},
            check=True,
            capture_output=True,
            text=True,
        )
        sequence = Path(gen.stdout.strip().splitlines()[-1])
        print(
            f"sequence synth lab seed {args.seed}, first {args.frames} of {args.loop_frames} frames "
            f"{args.width}x{args.height}; preset paper, "
            f"first frame {args.first_iters} steps; device {args.device}; threads {args.threads}; "
            f"against {args.against or '-'}; new-engine overrides {args.set or '-'}",
            flush=True,
        )
        header = (
            f"{'F':<10} {'engine':<6} {'first s':>8} {'track ms/frame':>15} {'map ms/call':>12} "
            f"{'peak RSS MB':>12} {'ATE cm':>7} {'wall s':>7}"
        )
        print(header, flush=True)
        for label in args.fields or list(FIELDS):
            rows = {}
            for name, root, extra in engines:
                r = rows[name] = run_child(root, label, sequence, args, extra)
                status = "" if r["status"] == "succeeded" else f"  ({r['status']})"
                print(
                    f"{label:<10} {name:<6} {r['first_frame_s']:>8.1f} {r['tracking_ms']:>15.1f} {r['mapping_ms']:>12.1f} "
                    f"{r['peak_mb']:>12.0f} {r['ate_cm']:>7.2f} {r['wall_s']:>7.1f}{status}",
                    flush=True,
                )
            if "old" in rows:
                old, new = rows["old"], rows["new"]
                ate_ok = new["ate_cm"] <= 1.5 * old["ate_cm"] + 0.2
                print(
                    f"{label:<10} {'ratio':<6} {_ratio(old['first_frame_s'], new['first_frame_s']):>8} "
                    f"{_ratio(old['tracking_ms'], new['tracking_ms']):>15} {_ratio(old['mapping_ms'], new['mapping_ms']):>12} "
                    f"{_ratio(old['peak_mb'], new['peak_mb']):>12} {'ok' if ate_ok else 'WORSE':>7}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
