"""Service subcommands of `nerfslam`: serve, db, users, tokens, datasets register, demo (see engine/cli.py; the
client's submit and results are client.rest's)."""

from __future__ import annotations

import importlib.util
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from engine.cli import positive_int
from engine.errors import UserError
from engine.commands.data import datasets_subcommands

if importlib.util.find_spec("fastapi") is None:  # no service extra: engine.cli leaves these commands out
    raise ModuleNotFoundError("the service extra is not installed", name="fastapi")

if TYPE_CHECKING:
    from server.services import Services
    from server.settings import Settings

# The settings, the database and the embedded workers are imported by the commands that use them, not here:
# building the parser (`nerfslam --help`, `submit`, `results`) loads none of them (docs/architecture.md).

if TYPE_CHECKING:
    from server.services import Services


def register(sub) -> None:
    """Add the service's subcommands to the `nerfslam` parser."""
    serve = sub.add_parser("serve", help="run the evaluation service: REST API + embedded workers (one by default)")
    serve.add_argument(
        "--data-dir", type=Path, help="database, broker and artifacts (default $NERFSLAM_DATA_DIR or ./data)"
    )
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--no-worker", action="store_true", help="API only (workers run elsewhere)")
    serve.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="embedded workers, one run's sequence each at a time; the cores are split between them (default 1)",
    )
    serve.add_argument("--no-access-log", action="store_true", help="do not log every HTTP request")
    serve.add_argument(
        "--worker-log", type=Path, help="append the embedded workers' output to this file (default: this terminal)"
    )
    serve.set_defaults(func=run_serve)

    db = sub.add_parser("db", help="apply or revert the database migrations")
    db_commands = db.add_subparsers(dest="db_command", required=True, metavar="SUBCOMMAND")
    up = db_commands.add_parser("upgrade", help="migrate to a revision (default head)")
    up.add_argument("revision", nargs="?", default="head")
    up.set_defaults(func=lambda args: _migrate("upgrade", args.revision))
    down = db_commands.add_parser("downgrade", help="revert to a revision (default base: drops every table)")
    down.add_argument("revision", nargs="?", default="base")
    down.set_defaults(func=lambda args: _migrate("downgrade", args.revision))
    rebuild = db_commands.add_parser(
        "rebuild-boards", help="rebuild every board from the runs stored (a repair: the boards are kept as runs change)"
    )
    _data_dir_flag(rebuild)
    rebuild.set_defaults(func=run_rebuild_boards)

    users = sub.add_parser("users", help="the service's users: who owns tokens and runs")
    user_commands = users.add_subparsers(dest="users_command", required=True, metavar="SUBCOMMAND")
    create_user = user_commands.add_parser("create", help="create a user (then: nerfslam tokens create --user NAME)")
    create_user.add_argument("name", help="1..100 letters, digits, '.', '_', '@' or '-'")
    create_user.add_argument("--email")
    create_user.add_argument("--admin", action="store_true", help="may act on any run, user and token")
    _data_dir_flag(create_user)
    _limit_flags(create_user)
    create_user.set_defaults(func=run_users_create)
    list_users = user_commands.add_parser("list", help="every user, their limits and live tokens")
    _data_dir_flag(list_users)
    list_users.set_defaults(func=run_users_list)
    limits = user_commands.add_parser("limits", help="set a user's own limits (-1: back to the server's setting)")
    limits.add_argument("name")
    _data_dir_flag(limits)
    _limit_flags(limits)
    limits.set_defaults(func=run_users_limits)

    tokens = sub.add_parser("tokens", help="API tokens of the service's users")
    token_commands = tokens.add_subparsers(dest="tokens_command", required=True, metavar="SUBCOMMAND")
    create = token_commands.add_parser("create", help="create a token and print it (shown only this once)")
    create.add_argument("--user", required=True, help="the user it belongs to (nerfslam users create NAME)")
    create.add_argument("--name", help="what it is for (default: the user's name)")
    create.add_argument(
        "--scope",
        dest="scopes",
        action="append",
        choices=["submit", "admin"],
        help="repeatable; default submit. admin (an admin user only): any run, user, token, dataset",
    )
    create.add_argument("--expires-days", type=float, help="it stops working after this many days")
    _data_dir_flag(create)
    create.set_defaults(func=run_tokens_create)
    list_tokens = token_commands.add_parser("list", help="tokens (never their secrets), oldest first")
    list_tokens.add_argument("--user", help="one user's only")
    _data_dir_flag(list_tokens)
    list_tokens.set_defaults(func=run_tokens_list)
    revoke = token_commands.add_parser("revoke", help="revoke a token by id")
    revoke.add_argument("id", type=int)
    _data_dir_flag(revoke)
    revoke.set_defaults(func=run_tokens_revoke)

    register_cmd = datasets_subcommands(sub).add_parser("register", help="register a dataset root with the service")
    register_cmd.add_argument("name", help="the dataset a scenario uses: replica, neuralrgbd, scannet, tum")
    register_cmd.add_argument("root", type=Path, help="the folder holding its sequences")
    _data_dir_flag(register_cmd)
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
    demo.add_argument(
        "--workers",
        type=positive_int,
        help="embedded workers (default: one per core, at most one per demo sequence: they run side by side)",
    )
    demo.add_argument(
        "--plugins",
        action="store_true",
        help="also submit one run per installed F or G plugin (docs/extending.md), beside the demo's own",
    )
    demo.add_argument("--exit", action="store_true", help="stop the service after printing the leaderboard")
    demo.set_defaults(func=run_demo)


def _settings(data_dir: Path | None = None) -> Settings:
    from server.settings import Settings

    return Settings(data_dir=data_dir) if data_dir is not None else Settings()


def _data_dir_flag(parser) -> None:
    parser.add_argument(
        "--data-dir",
        type=Path,
        help="the service's data directory, as given to `nerfslam serve` (default $NERFSLAM_DATA_DIR or ./data; "
        "the demo's is .demo); NERFSLAM_DATABASE_URL, when set, names the database instead",
    )


def _open(args, *, writes: bool = False) -> Services:
    """The services of the data directory (or database) the command names. A write first says which database it
    writes: a token written into another service's database is refused with a 401 where it is used."""
    from server.embedded import open_services

    services = open_services(_settings(args.data_dir))
    if writes:
        print(f"database: {_redacted(services.settings.resolved_database_url)}")
    return services


def _reading(args):
    """Sessions on the database the command names, for a command that only reads: the database is checked to be
    at the latest revision, not migrated, and neither Alembic nor the service's scenarios are loaded."""
    from server.db import check_revision, make_engine, make_session_factory

    settings = _settings(args.data_dir)
    engine = make_engine(settings.resolved_database_url)
    try:
        check_revision(engine)
    except ValueError as exc:
        raise UserError(f"{_redacted(settings.resolved_database_url)}: {exc}") from None
    return settings, make_session_factory(engine)


def _migrate(direction: str, revision: str) -> int:
    from server.db import downgrade_database, upgrade_database

    url = _settings().resolved_database_url
    (upgrade_database if direction == "upgrade" else downgrade_database)(url, revision)
    print(f"database {direction}d to {revision}: {_redacted(url)}")
    return 0


def run_rebuild_boards(args) -> int:
    """The full rebuild of server.boards.state, in one transaction: API processes read the rebuilt boards whole
    at their next request."""
    import time

    from server.boards.state import rebuild_boards
    from server.db import session_scope

    services = _open(args, writes=True)
    started = time.perf_counter()
    with session_scope(services.factory) as session:
        rows = rebuild_boards(session)
    print(f"rebuilt the boards: {rows} rows in {time.perf_counter() - started:.1f} s")
    return 0


def _redacted(url: str) -> str:
    from sqlalchemy.engine import make_url

    return make_url(url).render_as_string(hide_password=True)


SWITCH_INTERVAL_S = 0.001  # the API process's sys.setswitchinterval (its effect: docs/benchmarks.md, "Service load")


def run_serve(args) -> int:
    """API in this process (uvicorn), `--workers` Celery workers as child processes, sharing the settings."""
    import uvicorn

    from server.app import create_app
    from server.db import upgrade_database
    from server.embedded import exit_on_sigterm, start_workers, stop_workers

    settings = _settings(args.data_dir)
    settings.ensure_dirs()
    upgrade_database(settings.resolved_database_url)
    exit_on_sigterm()
    # a request back from the database waits for the interpreter lock until the thread holding it (a board
    # page rendering, say) is asked to let go: after 1 ms instead of CPython's 5, for each of its round trips
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    workers = [] if args.no_worker else start_workers(settings, args.workers, log_file=args.worker_log)
    try:
        uvicorn.run(
            create_app(settings), host=args.host, port=args.port, log_level="info", access_log=not args.no_access_log
        )
    finally:
        stop_workers(workers)
    return 0


LIMITS = ("max_active_runs", "max_runs_per_day", "max_writes_per_minute")


def _limit_flags(parser) -> None:
    for key in LIMITS:
        parser.add_argument(
            "--" + key.replace("_", "-"), type=int, help=f"this user's {key} (0: none; default: NERFSLAM_{key.upper()})"
        )


def run_users_create(args) -> int:
    from server.db import session_scope
    from server.security import create_user

    services = _open(args, writes=True)
    limits = {key: getattr(args, key) for key in LIMITS if getattr(args, key) is not None}
    try:
        with session_scope(services.factory) as s:
            user = create_user(s, args.name, email=args.email, is_admin=args.admin, **limits)
            user_id = user.id
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(f"user {user_id} {args.name!r}{' (admin)' if args.admin else ''}; give it a token with")
    data_dir = f" --data-dir {shlex.quote(str(args.data_dir))}" if args.data_dir is not None else ""
    scopes = " --scope submit --scope admin" if args.admin else ""
    print(f"  nerfslam tokens create --user {args.name}{data_dir}{scopes}")
    return 0


def run_users_list(args) -> int:
    from sqlalchemy import select

    from server import models
    from server.db import session_scope, utcnow
    from server.quotas import limits_of

    settings, factory = _reading(args)
    with session_scope(factory) as s:
        now = utcnow()
        print("id  name  admin  active/day/minute limits  live tokens  email")
        for user in s.scalars(select(models.User).order_by(models.User.id)):
            limits = limits_of(settings, user)
            live = [t for t in user.tokens if t.revoked_at is None and (t.expires_at is None or t.expires_at > now)]
            print(
                f"{user.id}  {user.name}  {'yes' if user.is_admin else 'no'}  "
                f"{limits.max_active_runs}/{limits.max_runs_per_day}/{limits.max_writes_per_minute}  "
                f"{len(live)}  {user.email or '-'}"
            )
    return 0


def run_users_limits(args) -> int:
    from server.db import session_scope
    from server.security import find_user

    services = _open(args, writes=True)
    try:
        with session_scope(services.factory) as s:
            user = find_user(s, args.name)
            for key in LIMITS:
                value = getattr(args, key)
                if value is not None:
                    setattr(user, key, None if value < 0 else value)
            shown = ", ".join(
                f"{key}={getattr(user, key) if getattr(user, key) is not None else 'default'}" for key in LIMITS
            )
    except ValueError as exc:
        raise UserError(str(exc)) from None
    print(f"user {args.name!r}: {shown}")
    return 0


def run_tokens_create(args) -> int:
    from datetime import timedelta

    from server.db import session_scope, utcnow
    from server.security import create_token, find_user

    services = _open(args, writes=True)
    scopes = args.scopes or ["submit"]
    expires = None if args.expires_days is None else utcnow() + timedelta(days=args.expires_days)
    try:
        with session_scope(services.factory) as s:
            row, token = create_token(s, services.secret_key, find_user(s, args.user), args.name, scopes, expires)
            token_id, label = row.id, row.name
    except ValueError as exc:
        raise UserError(str(exc)) from None
    until = "" if expires is None else f", until {expires:%Y-%m-%d %H:%M} UTC"
    print(f"token {token_id} {label!r} of user {args.user!r} ({', '.join(scopes)}{until}); it is shown only now:")
    print(token)
    return 0


def run_tokens_list(args) -> int:
    from server.db import session_scope
    from server.security import listed_tokens

    def when(moment) -> str:
        return "-" if moment is None else f"{moment:%Y-%m-%d %H:%M}"

    _, factory = _reading(args)
    with session_scope(factory) as s:
        print("id  user  name  prefix  scopes  created  expires  last used  revoked  (UTC)")
        for t in listed_tokens(s, user=args.user):
            print(
                f"{t.id}  {t.user.name}  {_printable(t.name)}  {t.prefix}...  {','.join(t.scopes)}  {when(t.created_at)}  "
                f"{when(t.expires_at)}  {when(t.last_used_at)}  {when(t.revoked_at)}"
            )
    return 0


def _printable(text: str) -> str:
    """`text` with every character a terminal would act on (escape sequences, direction overrides) escaped as
    Python writes it, so a stored name cannot rewrite the listing it is printed in."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)


def run_tokens_revoke(args) -> int:
    from server.db import session_scope
    from server.security import revoke_token

    services = _open(args, writes=True)
    try:
        with session_scope(services.factory) as s:
            revoke_token(s, args.id)
    except LookupError as exc:
        raise UserError(str(exc)) from None
    print(f"token {args.id} revoked")
    return 0


def run_datasets_register(args) -> int:
    from server import datasets
    from server.db import session_scope

    services = _open(args, writes=True)
    with session_scope(services.factory) as s:
        row = datasets.register(s, services.manifest, args.name, args.root)
        print(
            f"dataset {row.name} registered at {row.root}: {len(row.sequences_found)} sequences "
            f"({', '.join(row.sequences_found)})"
        )
    return 0


def run_demo(args) -> int:
    from server.demo import run_demo as demo

    return demo(
        args.workdir,
        args.port,
        args.scenario,
        args.overrides,
        exit_after=args.exit,
        workers=args.workers,
        plugins=args.plugins,
    )
