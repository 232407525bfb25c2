"""Service subcommands of `nerfslam`: serve, db, tokens, datasets register, demo, and the client's submit and
results (server/client.py; see engine/cli.py)."""

from __future__ import annotations

from pathlib import Path

from engine.errors import UserError
from engine.data.commands import datasets_subcommands
from server.embedded import exit_on_sigterm, open_services, start_worker, stop_worker
from server import client
from server.settings import Settings


def register(sub) -> None:
    """Add the service's subcommands to the `nerfslam` parser."""
    serve = sub.add_parser("serve", help="run the evaluation service: REST API + one worker (embedded by default)")
    serve.add_argument(
        "--data-dir", type=Path, help="database, broker and artifacts (default $NERFSLAM_DATA_DIR or ./data)"
    )
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--no-worker", action="store_true", help="API only (workers run elsewhere)")
    serve.add_argument("--no-access-log", action="store_true", help="do not log every HTTP request")
    serve.set_defaults(func=run_serve)

    db = sub.add_parser("db", help="apply or revert the database migrations")
    db_commands = db.add_subparsers(dest="db_command", required=True, metavar="SUBCOMMAND")
    up = db_commands.add_parser("upgrade", help="migrate to a revision (default head)")
    up.add_argument("revision", nargs="?", default="head")
    up.set_defaults(func=lambda args: _migrate("upgrade", args.revision))
    down = db_commands.add_parser("downgrade", help="revert to a revision (default base: drops every table)")
    down.add_argument("revision", nargs="?", default="base")
    down.set_defaults(func=lambda args: _migrate("downgrade", args.revision))

    tokens = sub.add_parser("tokens", help="API tokens for the service's write endpoints")
    token_commands = tokens.add_subparsers(dest="tokens_command", required=True, metavar="SUBCOMMAND")
    create = token_commands.add_parser("create", help="create a token and print it (shown only this once)")
    create.add_argument("--name", required=True, help="who or what uses it")
    create.add_argument("--admin", action="store_true", help="may also register datasets")
    create.set_defaults(func=run_tokens_create)
    revoke = token_commands.add_parser("revoke", help="revoke a token by id")
    revoke.add_argument("id", type=int)
    revoke.set_defaults(func=run_tokens_revoke)

    register_cmd = datasets_subcommands(sub).add_parser("register", help="register a dataset root with the service")
    register_cmd.add_argument("name", help="the dataset a scenario uses: replica, neuralrgbd, scannet, tum")
    register_cmd.add_argument("root", type=Path, help="the folder holding its sequences")
    register_cmd.set_defaults(func=run_datasets_register)

    demo = sub.add_parser("demo", help="start the service, submit a quick run on demo-lab, print its leaderboard")
    demo.add_argument("--workdir", type=Path, default=Path(".demo"), help="data directory of the demo service")
    demo.add_argument("--port", type=int, default=8000)
    demo.add_argument("--scenario", default="demo-lab")
    demo.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override of the quick preset (repeatable)",
    )
    demo.add_argument("--exit", action="store_true", help="stop the service after printing the leaderboard")
    demo.set_defaults(func=run_demo)

    client.register(sub)  # submit, results: a client of a remote service


def _settings(data_dir: Path | None = None) -> Settings:
    return Settings(data_dir=data_dir) if data_dir is not None else Settings()


def _migrate(direction: str, revision: str) -> int:
    from server.db import downgrade_database, upgrade_database

    url = _settings().resolved_database_url
    (upgrade_database if direction == "upgrade" else downgrade_database)(url, revision)
    print(f"database {direction}d to {revision}: {_redacted(url)}")
    return 0


def _redacted(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


def run_serve(args) -> int:
    """API in this process (uvicorn), one Celery worker as a child process, sharing the settings."""
    import uvicorn

    from server.app import create_app
    from server.db import upgrade_database

    settings = _settings(args.data_dir)
    settings.ensure_dirs()
    upgrade_database(settings.resolved_database_url)
    exit_on_sigterm()
    worker = None if args.no_worker else start_worker(settings)
    try:
        uvicorn.run(
            create_app(settings), host=args.host, port=args.port, log_level="info", access_log=not args.no_access_log
        )
    finally:
        if worker is not None:
            stop_worker(worker)
    return 0


def run_tokens_create(args) -> int:
    from server.db import session_scope
    from server.security import create_token

    services = open_services(_settings())
    try:
        with session_scope(services.factory) as s:
            row, token = create_token(s, services.secret_key, args.name, is_admin=args.admin)
            token_id = row.id
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(f"token {token_id} ({'admin' if args.admin else 'submit'}) for {args.name!r}; it is shown only now:")
    print(token)
    return 0


def run_tokens_revoke(args) -> int:
    from server import models
    from server.db import session_scope, utcnow

    services = open_services(_settings())
    with session_scope(services.factory) as s:
        row = s.get(models.ApiToken, args.id)
        if row is None:
            raise UserError(f"no token with id {args.id}")
        row.revoked_at = utcnow()
    print(f"token {args.id} revoked")
    return 0


def run_datasets_register(args) -> int:
    from server import datasets
    from server.db import session_scope

    services = open_services(_settings())
    with session_scope(services.factory) as s:
        row = datasets.register(s, services.manifest, args.name, args.root)
        print(
            f"dataset {row.name} registered at {row.root}: {len(row.sequences_found)} sequences "
            f"({', '.join(row.sequences_found)})"
        )
    return 0


def run_demo(args) -> int:
    from server.demo import run_demo as demo

    return demo(args.workdir, args.port, args.scenario, args.overrides, exit_after=args.exit)
