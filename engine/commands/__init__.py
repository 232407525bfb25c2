"""The `nerfslam` subcommands of the engine, one module per area (data, metrics, slam, studies); each has a
`register(subparsers)` named in pyproject.toml's `nerfslam.commands` entry points (engine.cli)."""
