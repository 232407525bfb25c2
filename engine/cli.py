"""`nerfslam`: one console script; each area of the code registers its own subcommands.

The subcommands are found through the `nerfslam.commands` entry-point group (pyproject.toml), so the
engine's own commands (`run`, `eval`, `datasets`, `study`, `schema`) work from an install of the engine
alone, and the service's (`serve`, `db`, `tokens`, `demo`, `datasets register`) join them where the
`service` extra is installed. This module knows no command module by name.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import entry_points

from engine.errors import DatasetError, UserError

COMMAND_GROUP = "nerfslam.commands"  # name -> a function register(subparsers); each subcommand sets func(args) -> int
SERVICE_HINT = (
    "the service commands (serve, db, tokens, demo) need the service extra: pip install 'nerfslam-bench[service]'"
)


def positive_int(text: str) -> int:
    """argparse type of every subcommand's counts (frames, steps, workers): a whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got '{text}'")
    return value


def build_parser() -> argparse.ArgumentParser:
    # the epilog keeps its lines as written: the install hint is never broken across two
    parser = argparse.ArgumentParser(
        prog="nerfslam",
        description="Neural implicit RGB-D SLAM benchmark",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    missing: list[str] = []
    # by name: "data" registers the `datasets` parser before "service" adds `datasets register` to it
    for entry in sorted(entry_points(group=COMMAND_GROUP), key=lambda e: e.name):
        try:
            register = entry.load()
        except ModuleNotFoundError as exc:  # an extra that is not installed: its commands are absent
            missing.append(f"{entry.name} ({exc.name} is not installed)")
            continue
        register(sub)
    if missing:
        parser.epilog = f"not available here: {', '.join(missing)};\n{SERVICE_HINT}"
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (UserError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
