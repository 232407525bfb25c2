"""Service subcommands of `nerfslam`: serve, db, tokens, datasets register, demo (see engine/cli.py)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

from engine.cli import UserError
from engine.data.commands import datasets_subcommands
from server.settings import Settings


def register(sub) -> None:
    """Add the service's subcommands to the `nerfslam` parser."""
    serve = sub.add_parser("serve", help="run the evaluation service: REST API + one worker (embedded by default)")
    serve.add_argument("--data-dir", type=Path, help="database, broker and artifacts (default $NERFSLAM_DATA_DIR or ./data)")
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
    demo.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                      help="override of the quick preset (repeatable)")
    demo.add_argument("--exit", action="store_true", help="stop the service after printing the leaderboard")
    demo.set_defaults(func=run_demo)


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


def _services(settings: Settings):
    from server.app import build_services
    from server.db import upgrade_database

    upgrade_database(settings.resolved_database_url)
    return build_services(settings)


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
        uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level="info",
                    access_log=not args.no_access_log)
    finally:
        if worker is not None:
            stop_worker(worker)
    return 0


def exit_on_sigterm() -> None:
    """Make SIGTERM raise SystemExit, so `finally` blocks stop the child processes. Python's default
    SIGTERM ends the process at once, and uvicorn re-raises a SIGTERM it caught after its own shutdown:
    without this, `kill` (or the demo stopping its server) would leave the worker running, orphaned."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


def worker_env(settings: Settings) -> dict[str, str]:
    """The environment that gives a worker process the same settings as this one."""
    env = dict(os.environ)
    for name, value in settings.model_dump().items():
        if value is not None and value != "":
            env[f"NERFSLAM_{name.upper()}"] = str(value)
    env["NERFSLAM_DATA_DIR"] = str(settings.data_dir.resolve())
    env["NERFSLAM_DATABASE_URL"] = settings.resolved_database_url
    env["NERFSLAM_BROKER_URL"] = settings.resolved_broker_url
    return env


def start_worker(settings: Settings, log_file: Path | None = None) -> subprocess.Popen:
    """One Celery worker (prefork, concurrency 1) in its own process group."""
    out = open(log_file, "ab") if log_file else None
    return subprocess.Popen(
        [sys.executable, "-m", "celery", "-A", "worker.celery_app", "worker", "-Q", "evaluation", "-c", "1",
         "--loglevel", "INFO", "-n", f"embedded-{os.getpid()}@%h"],
        env=worker_env(settings), start_new_session=True, stdout=out, stderr=subprocess.STDOUT if out else None,
    )


def stop_worker(worker: subprocess.Popen, timeout: float = 20.0) -> None:
    """Warm shutdown (the running task finishes its frame and is requeued by the sweeper if cut), then kill."""
    if worker.poll() is None:
        os.killpg(worker.pid, signal.SIGTERM)
        try:
            worker.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(worker.pid, signal.SIGKILL)
            worker.wait()


def run_tokens_create(args) -> int:
    from server.db import session_scope
    from server.security import create_token

    services = _services(_settings())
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

    services = _services(_settings())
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

    services = _services(_settings())
    with session_scope(services.factory) as s:
        row = datasets.register(s, services.manifest, args.name, args.root)
        print(f"dataset {row.name} registered at {row.root}: {len(row.sequences_found)} sequences "
              f"({', '.join(row.sequences_found)})")
    return 0


def run_demo(args) -> int:
    from server.demo import run_demo as demo

    return demo(args.workdir, args.port, args.scenario, args.overrides, exit_after=args.exit)
