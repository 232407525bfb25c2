"""`nerfslam`: one console script; each area of the code registers its own subcommands."""
from __future__ import annotations

import argparse
import sys

# module -> it defines register(subparsers); each subcommand sets `func(args) -> int`
COMMAND_MODULES = (
    "engine.data.commands",  # datasets fetch | verify | synth
    "engine.metrics.commands",  # eval
    "engine.slam.commands",  # run
    "engine.studies_commands",  # study init | tradeoff
    "server.commands",  # serve, db, tokens, datasets register, demo (the service)
)


class UserError(Exception):
    """A mistake in what the user asked for; printed without a traceback, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = argparse.ArgumentParser(prog="nerfslam", description="Neural implicit RGB-D SLAM benchmark")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from engine.data.sequence import DatasetError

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
