"""Subcommands of `nerfslam` for this area (see engine/cli.py)."""


def register(sub) -> None:
    """Add this area's subcommands to the `nerfslam` parser."""
