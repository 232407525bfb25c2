"""`nerfslam datasets fetch | verify | synth` (see engine/cli.py for the command contract)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from engine.cli import positive_int
from engine.errors import DatasetError, UserError

FETCHABLE = ("replica", "neuralrgbd", "tum", "scannet")

if TYPE_CHECKING:
    from engine.data.sequence import Sequence


def datasets_subcommands(sub) -> argparse._SubParsersAction:
    """The subcommand table of `nerfslam datasets`, created on first use (the service adds `register` to it)."""
    datasets = sub.choices.get("datasets")
    if datasets is None:
        datasets = sub.add_parser("datasets", help="fetch, verify, generate or register RGB-D sequences")
        datasets.subcommands = datasets.add_subparsers(dest="datasets_command", required=True, metavar="SUBCOMMAND")
    return datasets.subcommands


def register(sub) -> None:
    """Add `datasets` and its subcommands to the `nerfslam` parser."""
    commands = datasets_subcommands(sub)

    fetch = commands.add_parser("fetch", help="download, unpack and verify an official dataset")
    fetch.add_argument("dataset", choices=FETCHABLE)
    fetch.add_argument(
        "--dest",
        type=Path,
        default=Path("datasets"),
        help="folder to unpack into, as <dest>/<dataset>/ (default: ./datasets)",
    )
    fetch.add_argument(
        "--mirror", default=None, help="base URL replacing the official hosts (default: $NERFSLAM_DATASET_MIRROR)"
    )
    fetch.set_defaults(func=run_fetch)

    verify = commands.add_parser("verify", help="check a sequence folder or a dataset root holding several")
    verify.add_argument("dir", type=Path)
    verify.add_argument(
        "--all-frames", action="store_true", help="read every frame (default: the first and the last of each sequence)"
    )
    verify.set_defaults(func=run_verify)

    synth = commands.add_parser("synth", help="generate a synthetic indoor scene in a real format")
    synth.add_argument("out", type=Path)
    synth.add_argument("--kind", choices=("lab", "practical"), default="lab")
    synth.add_argument("--frames", type=positive_int, default=100)
    synth.add_argument("--size", type=_image_size, default=(320, 240), metavar="WxH")
    synth.add_argument("--seed", type=int, default=0)
    synth.add_argument("--format", choices=("replica", "neuralrgbd"), default="replica")
    synth.set_defaults(func=run_synth)


def _image_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 320x240, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be positive, got {text!r}")
    return width, height


def describe(sequence: Sequence) -> str:
    """One line: name, format, frames, valid poses, image size, intrinsics and bound."""
    k = sequence.intrinsics
    bound = "none published" if sequence.bound is None else " ".join(f"[{lo:g},{hi:g}]" for lo, hi in sequence.bound)
    return (
        f"{sequence.name}: format {sequence.format}, {len(sequence)} frames, "
        f"{int(sequence.valid.sum())} valid poses, {k.width}x{k.height}, "
        f"fx {k.fx:g} fy {k.fy:g} cx {k.cx:g} cy {k.cy:g}, bound {bound}"
    )


def run_verify(args) -> int:
    from engine.data import find_sequences, open_sequence

    paths = find_sequences(args.dir)
    if not paths:
        raise DatasetError(
            f"{args.dir}: no sequence layout found here or below (Replica results/ + traj.txt, "
            "NeuralRGBD images/ + poses.txt, ScanNet color/ + pose/, TUM rgb.txt + depth.txt)"
        )
    failures = 0
    for path in paths:
        try:
            sequence = open_sequence(path)
            indices = range(len(sequence)) if args.all_frames else sorted({0, len(sequence) - 1})
            for i in indices:
                sequence.frame(i)
        except DatasetError as exc:
            print(f"error: {exc}", file=sys.stderr)
            failures += 1
            continue
        print(describe(sequence))
    if failures:
        print(f"{failures} of {len(paths)} sequences failed", file=sys.stderr)
        return 2
    return 0


def run_fetch(args) -> int:
    from engine.data.fetch import SCANNET_INSTRUCTIONS, fetch

    if args.dataset == "scannet":
        print(SCANNET_INSTRUCTIONS.format(dest=args.dest))
        return 0
    for sequence in fetch(args.dataset, args.dest, mirror=args.mirror):
        print(describe(sequence))
    return 0


def run_synth(args) -> int:
    from engine.data.synthetic import generate_scene  # imported here: it pulls in open3d

    width, height = args.size
    try:
        path = generate_scene(
            out=args.out,
            kind=args.kind,
            frames=args.frames,
            width=width,
            height=height,
            seed=args.seed,
            fmt=args.format,
        )
    except ValueError as exc:  # the generator's word for a bad request, e.g. output that already exists
        raise UserError(str(exc)) from exc
    print(f"wrote {path}")
    return 0
