"""`nerfslam run` (one engine run on one sequence, evaluated and written) and `nerfslam schema`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from engine.errors import UserError

if TYPE_CHECKING:
    from engine.results import SequenceSummary


def register(sub) -> None:
    """Add `run` and `schema` to the `nerfslam` parser."""
    from engine import presets
    from engine.metrics.catalog import DEFAULT_EVAL_SAMPLES

    run = sub.add_parser("run", help="run the SLAM engine on one sequence, evaluate it and write the results")
    source = run.add_mutually_exclusive_group()
    source.add_argument("--preset", choices=presets.names(), help="a named config (default: paper)")
    source.add_argument("--config", type=Path, help="a YAML/JSON config file (over the paper defaults)")
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one key, dotted path, e.g. --set tracking.iters=10 (repeatable)",
    )
    run.add_argument("--dataset", type=Path, required=True, help="the sequence folder (any supported format)")
    run.add_argument("--out", type=Path, required=True, help="output folder (must not hold a run already)")
    run.add_argument(
        "--poses",
        metavar="gt|FILE",
        help="map from given poses, tracking off: 'gt' or a TUM / traj.txt trajectory file",
    )
    run.add_argument("--no-eval", action="store_true", help="skip the evaluation against ground truth")
    run.add_argument(
        "--protocol",
        choices=("paper", "symmetric"),
        default="paper",
        help="how the reconstruction is scored: paper (the reconstruction culled, the ground truth as "
        "released) or symmetric (both culled; sequences that see part of a room); docs/protocol.md",
    )
    run.add_argument(
        "--eval-samples",
        type=int,
        default=DEFAULT_EVAL_SAMPLES,
        metavar="N",
        help=f"surface samples per mesh for Acc / Comp (default {DEFAULT_EVAL_SAMPLES}, the service's)",
    )
    run.set_defaults(func=run_command)

    schema = sub.add_parser("schema", help="print the JSON Schema of the experiment config")
    schema.set_defaults(func=lambda args: print(json.dumps(_schema(), indent=2)) or 0)


def _schema() -> dict:
    from engine.config import config_schema

    return config_schema()


def _pose_overrides(poses: str | None) -> list[str]:
    if poses is None:
        return []
    if poses == "gt":
        return ["poses.source=gt"]
    path = Path(poses)
    if not path.is_file():
        raise UserError(f"--poses: {path} is not a file; give 'gt' or a TUM / traj.txt trajectory file")
    return ["poses.source=file", f"poses.path={json.dumps(str(path.resolve()))}"]


def run_command(args) -> int:
    """`nerfslam run`: validate everything first, then run, evaluate and write; exit 1 unless succeeded."""
    from tqdm import tqdm

    from engine.config import load_config
    from engine.data import open_sequence
    from engine.pipeline import run_and_evaluate

    config = load_config(args.preset, args.config, [*args.overrides, *_pose_overrides(args.poses)])
    if (args.out / "metrics.json").exists():
        raise UserError(f"--out {args.out} already holds a run (metrics.json); choose another folder")
    sequence = open_sequence(args.dataset)
    frames = len(sequence) if config.max_frames is None else min(len(sequence), config.max_frames)
    print(
        f"{sequence.name}: {len(sequence)} frames, {sequence.intrinsics.width}x{sequence.intrinsics.height}; "
        f"F = {config.field.type}, G = {config.renderer.type}, poses = {config.poses.source}"
    )
    with tqdm(total=frames, unit="frame", file=sys.stderr) as bar:

        def on_progress(progress) -> None:
            bar.update(progress.frames_done - bar.n)
            ate_text = "-" if progress.ate_cm is None else f"{progress.ate_cm:.2f} cm"
            bar.set_postfix_str(f"{progress.stage}, loss {progress.loss:.4f}, ATE {ate_text}")

        outcome = run_and_evaluate(
            config,
            sequence,
            args.out,
            on_progress=on_progress,
            evaluate=not args.no_eval,
            protocol=args.protocol,
            eval_samples=args.eval_samples,
        )
    for line in outcome.log:
        print(line)
    _print_summary(outcome.summary)
    print(f"status {outcome.status}" + (f": {outcome.error}" if outcome.error else "") + f"; written to {args.out}")
    return 0 if outcome.status == "succeeded" else 1


def _print_summary(summary: SequenceSummary) -> None:
    from engine.metrics.evaluate import format_metrics_table

    values = summary.model_dump(exclude_unset=True)
    shown = {k: v for k, v in values.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    print(format_metrics_table({k: float(v) for k, v in shown.items()}))
