"""Hardware-aware queues: workers consume the queue of their kind, the API sends to the configured kind, compose
runs CPU and GPU workers on separate queues with each GPU worker pinned to its own device."""

from __future__ import annotations

import os
import re
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
import yaml
from kombu import Connection
from kombu.exceptions import ChannelError
from sqlalchemy import select

import engine.process as process
from server import models
from server.db import session_scope, upgrade_database
from server.scenarios import load_manifest
from server.settings import Settings
from tests.support.dockerfile import ROOT, instructions
from tests.support.service import fresh_redis
from worker import celery_app
from server.queues import SEQUENCE_TASK, WORKER_KINDS, make_celery, queue_for
from worker.celery_app import prepare_worker

KIND_ENV = ("CUDA_VISIBLE_DEVICES", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "PYTORCH_NVML_BASED_CUDA_CHECK")


@pytest.fixture
def worker_env(monkeypatch: pytest.MonkeyPatch):
    """prepare_worker writes the process environment: put it back afterwards."""
    for name in KIND_ENV:
        monkeypatch.setenv(name, "sentinel")
        monkeypatch.delenv(name)
    return monkeypatch


def _settings(tmp_path: Path, **values) -> Settings:
    return Settings(data_dir=tmp_path, **values)


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _default(value: str) -> str:
    """The value compose gives `${VAR:-default}` when VAR is unset."""
    match = re.fullmatch(r"\$\{\w+:-([^}]*)\}", str(value))
    return match.group(1) if match else str(value)


def test_queue_names():
    assert [queue_for(kind) for kind in (None, "cpu", "cuda")] == ["evaluation", "evaluation.cpu", "evaluation.cuda"]
    assert [queue_for(kind, "replica") for kind in (None, "cpu", "cuda")] == [
        "evaluation.replica",
        "evaluation.cpu.replica",
        "evaluation.cuda.replica",
    ]
    with pytest.raises(ValueError, match="unknown worker kind 'tpu'"):
        queue_for("tpu")
    with pytest.raises(ValueError, match="may not be named 'cpu'"):
        queue_for(None, "cpu")


def test_the_app_declares_every_queue_so_the_api_can_send_to_any(tmp_path: Path):
    app = make_celery(_settings(tmp_path))
    datasets = {spec.dataset for spec in load_manifest().scenarios}
    assert {"replica", "tum", "demo-lab"} <= datasets
    assert set(app.amqp.queues) == {
        queue_for(kind, dataset) for kind in (None, *WORKER_KINDS) for dataset in (None, *datasets)
    }
    # each binds on its own name: a publish by exchange and key reaches one kind's queue, never all of them
    assert {name: q.routing_key for name, q in app.amqp.queues.items()} == {n: n for n in app.amqp.queues}
    assert app.conf.task_default_queue == "evaluation"


@pytest.mark.parametrize("kind", ["cpu", None])
def test_a_worker_consumes_only_the_queue_of_its_kind(tmp_path: Path, worker_env, kind):
    app = make_celery(_settings(tmp_path))
    line = prepare_worker(_settings(tmp_path, worker_kind=kind, worker_threads=3), app, ["replica"])
    assert set(app.amqp.queues.consume_from) == {queue_for(kind), queue_for(kind, "replica")}
    assert f"queues {queue_for(kind)}, {queue_for(kind, 'replica')}, 3 torch threads" in line
    assert celery_app.os.environ["OMP_NUM_THREADS"] == "3"
    if kind == "cpu":
        assert celery_app.os.environ["CUDA_VISIBLE_DEVICES"] == ""  # the engine cannot pick a GPU
    else:
        assert "CUDA_VISIBLE_DEVICES" not in celery_app.os.environ


def test_queues_named_with_q_win(tmp_path: Path, worker_env):
    # the embedded worker names `-Q evaluation`; Celery selects it after this hook, so the hook must not narrow
    app = make_celery(_settings(tmp_path))
    prepare_worker(_settings(tmp_path, worker_kind="cpu"), app, ["replica"], cli_queues="evaluation")
    assert set(app.amqp.queues.consume_from) == set(app.amqp.queues)


def test_a_cuda_worker_without_a_gpu_does_not_start(tmp_path: Path, worker_env):
    worker_env.setenv("NERFSLAM_WORKER_KIND", "cuda")
    worker_env.setenv("NERFSLAM_DATA_DIR", str(tmp_path))
    upgrade_database(_settings(tmp_path).resolved_database_url)  # a worker reads the registered datasets first
    app = make_celery(_settings(tmp_path))
    if torch.cuda.is_available():
        celery_app._on_worker_start(instance=SimpleNamespace(app=app), options={})
        assert "evaluation.cuda" in app.amqp.queues.consume_from
    else:
        with pytest.raises(SystemExit, match="worker not started: NERFSLAM_WORKER_KIND=cuda but torch"):
            celery_app._on_worker_start(instance=SimpleNamespace(app=app), options={})


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        ({"cpu.max": "150000 100000\n"}, 2),  # 1.5 cores of quota: 2 threads
        ({"cpu.max": "100000 100000\n"}, 1),
        ({"cpu.max": "max 100000\n"}, None),  # no quota: the affinity
        ({"cpu/cpu.cfs_quota_us": "300000\n", "cpu/cpu.cfs_period_us": "100000\n"}, 3),  # cgroup v1
        ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, None),
        ({"cpu.max": "garbage"}, None),
    ],
)
def test_the_engine_default_threads_read_the_containers_cpu_quota(
    tmp_path: Path, files: dict[str, str], expected: int | None
):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    affinity = len(os.sched_getaffinity(0))
    assert process.default_threads(tmp_path) == (affinity if expected is None else min(affinity, expected))


def test_worker_threads_go_into_runs_that_name_none(tmp_path: Path):
    """NERFSLAM_WORKER_THREADS becomes a run's `threads` where its config names none; a config's own wins."""
    from engine.config import CONFIG_VERSION, load_config
    from worker.pipeline import run_config

    config = load_config("quick").model_dump(mode="json")
    assert run_config(config, CONFIG_VERSION, _settings(tmp_path, worker_threads=3)).threads == 3
    assert run_config({**config, "threads": 2}, CONFIG_VERSION, _settings(tmp_path, worker_threads=3)).threads == 2
    assert run_config(config, CONFIG_VERSION, _settings(tmp_path)).threads is None  # the engine's default applies


@pytest.fixture(params=["sqlite", pytest.param("redis", marks=pytest.mark.services)])
def broker_url(request, tmp_path: Path):
    """The embedded SQLite broker, and Redis (this test process's own database, emptied before and after; fails
    without Redis), where queue bindings live in the server as they do between compose's processes."""
    if request.param == "sqlite":
        yield ""
        return
    with fresh_redis() as url:
        yield url


def _messages(conn: Connection, queue) -> int:
    channel = conn.channel()
    try:
        return queue(channel).queue_declare(passive=True).message_count
    except ChannelError:  # Redis keeps no key for an empty queue, so a passive declare finds none
        return 0
    finally:
        channel.close()


def test_the_worker_image_names_no_queue():
    worker_cmd = [args for word, args in instructions() if word == "CMD"][-1]
    assert '"-Q"' not in worker_cmd, "the worker picks the queue of its kind; -Q would override it"


def test_compose_runs_cpu_and_gpu_workers_on_their_own_queues():
    compose = _compose()
    services = compose["services"]
    workers = {name: s for name, s in services.items() if name.startswith("worker")}
    assert "worker" in workers and any(name.startswith("worker-gpu") for name in workers)
    for name, service in workers.items():
        kind = service["environment"]["NERFSLAM_WORKER_KIND"]
        assert kind == ("cuda" if name.startswith("worker-gpu") else "cpu"), name
        assert "command" not in service, f"{name} overrides the image's command (and its queue)"
        Settings(worker_kind=kind, worker_threads=_default(service["environment"]["NERFSLAM_WORKER_THREADS"]))
    # the API sends to a kind some worker consumes, never to the kindless queue no compose worker takes
    hardware = _default(services["api"]["environment"]["NERFSLAM_DEFAULT_HARDWARE"])
    assert hardware in WORKER_KINDS and Settings(default_hardware=hardware).default_hardware == hardware
    for name, service in services.items():
        if not name.startswith("worker"):
            assert "NERFSLAM_WORKER_KIND" not in (service.get("environment") or {}), name


def test_compose_cpu_workers_size_their_threads_from_their_cpus():
    worker = _compose()["services"]["worker"]
    assert worker["cpus"] == worker["environment"]["NERFSLAM_WORKER_THREADS"]
    assert int(_default(worker["cpus"])) >= 1


def test_compose_pins_each_gpu_worker_to_its_own_device():
    services = _compose()["services"]
    gpus = {name: s for name, s in services.items() if name.startswith("worker-gpu")}
    assert len(gpus) >= 2
    seen: dict[str, str] = {}
    for name, service in gpus.items():
        devices = service["deploy"]["resources"]["reservations"]["devices"]
        assert len(devices) == 1 and devices[0]["driver"] == "nvidia" and "count" not in devices[0], name
        (device,) = devices[0]["device_ids"]
        assert device not in seen, f"{name} and {seen.get(device)} share GPU {device}"
        seen[device] = name
        assert name == f"worker-gpu{device}" and f"gpu{device}" in service["profiles"], name
    # `--profile gpu` starts exactly one GPU worker; GPU workers never start without a profile
    assert [name for name, s in gpus.items() if "gpu" in s["profiles"]] == ["worker-gpu0"]
    assert "profiles" not in services["worker"]


@pytest.fixture
def kind_api(tmp_path: Path):
    """An app on the embedded defaults whose tiny scenario asks for no kind, and a factory of ones that do."""
    import json

    from server.db import upgrade_database
    from tests.support.service import Api, make_settings, write_tiny_dataset

    root = write_tiny_dataset(tmp_path / "tiny")

    def make(scenario_hardware: str | None = None, **settings_values) -> Api:
        settings = make_settings(tmp_path / "data", **settings_values)
        manifest = json.loads(settings.scenarios_file.read_text())
        manifest["scenarios"][0]["hardware"] = scenario_hardware
        settings.scenarios_file.write_text(json.dumps(manifest))
        upgrade_database(settings.resolved_database_url)
        api = Api(settings)
        api.register_tiny(root)
        return api

    return make, root


@pytest.mark.parametrize(
    ("asked", "scenario", "default", "expected"),
    [
        ("cuda", "cpu", "cpu", "cuda"),  # the submission's own kind wins
        (None, "cuda", "cpu", "cuda"),  # else the scenario's
        (None, None, "cpu", "cpu"),  # else the deployment's NERFSLAM_DEFAULT_HARDWARE
        (None, None, None, None),  # else the kindless queue
    ],
)
def test_a_submission_runs_on_the_hardware_it_asks_for(kind_api, broker_url, asked, scenario, default, expected):
    make, root = kind_api
    api = make(scenario, default_hardware=default, broker_url=broker_url)
    queues = make_celery(api.services.settings).amqp.queues
    broker = api.services.settings.resolved_broker_url
    with Connection(broker) as conn:
        for queue in queues.values():
            queue(conn.default_channel).declare()
    body = {"hardware": asked} if asked else {}
    run_id = api.queue_tiny_run(root, **body)
    run = api.client.get(f"/api/v1/runs/{run_id}").json()
    assert run["hardware"] == expected
    with Connection(broker) as conn:  # one message per sequence, all on the queue of that kind and dataset
        assert {name: _messages(conn, q) for name, q in queues.items()} == {
            name: 2 * int(name == queue_for(expected, "tiny")) for name in queues
        }
        with conn.SimpleQueue(queues[queue_for(expected, "tiny")]) as simple:
            message = simple.get(timeout=10)
            with session_scope(api.services.factory) as s:
                task_id = s.scalar(
                    select(models.SequenceTask.id)
                    .join(models.SequenceTask.sequence)
                    .where(models.SequenceTask.run_id == run_id, models.Sequence.slug == "plane-a")
                )
            # the message names the run, the sequence (for the logs) and the task a worker claims by its key
            assert message.headers["task"] == SEQUENCE_TASK
            assert message.headers["argsrepr"] == f"[{run_id}, 'plane-a', {task_id}]"
            message.ack()
    page = api.client.get(f"/runs/{run_id}").text
    assert (f"{expected} workers" if expected else "any worker") in page
    assert api.client.post(f"/api/v1/runs/{run_id}/cancel", headers=api.auth).status_code == 202
    rerun = api.client.post(f"/api/v1/runs/{run_id}/rerun", headers=api.auth).json()
    assert rerun["hardware"] == expected  # the submission's kind, as every other field of it


def test_an_unknown_hardware_is_a_422_naming_the_field(kind_api):
    make, root = kind_api
    api = make()
    before = api.counts()
    resp = api.client.post(
        "/api/v1/runs",
        json={"method_name": "m", "scenario": "tiny", "preset": "quick", "hardware": "tpu"},
        headers=api.auth,
    )
    assert resp.status_code == 422
    (error,) = resp.json()["detail"]
    assert error["field"] == "hardware" and "'cpu' or 'cuda'" in error["msg"]
    assert api.counts() == before


def test_a_worker_that_loses_the_race_for_a_queue_row_still_starts(tmp_path: Path):
    """kombu's SQL transport (the embedded broker) looks a queue's row up and then inserts it, so a worker
    starting beside another can miss the other's row and fail the insert on the unique name: the worker died
    at start. Here the other worker's insert is made to land between the look-up and the insert."""
    import sqlite3

    from sqlalchemy import event
    from sqlalchemy.engine import Engine
    from sqlalchemy.exc import IntegrityError

    from worker.celery_app import declare_queues

    app = make_celery(_settings(tmp_path))
    declare_queues(app)  # the tables and every queue's row
    broker = tmp_path / "broker.sqlite"
    with sqlite3.connect(broker) as db:
        queues = {name for (name,) in db.execute("SELECT name FROM kombu_queue")}
        assert queues == set(app.amqp.queues)
        db.execute("DELETE FROM kombu_queue WHERE name = 'evaluation'")
    raced = []

    def the_other_worker_inserts_first(conn, cursor, statement, parameters, context, executemany):
        if statement.startswith("INSERT INTO kombu_queue") and "evaluation" in parameters and not raced:
            raced.append(True)
            with sqlite3.connect(broker) as other:
                other.execute("INSERT INTO kombu_queue (name) VALUES ('evaluation')")

    event.listen(Engine, "before_cursor_execute", the_other_worker_inserts_first)
    try:
        # what the consumer's own declaration does
        with (
            pytest.raises(IntegrityError, match="UNIQUE constraint failed: kombu_queue.name"),
            app.connection_for_write() as connection,
        ):
            app.amqp.queues["evaluation"].bind(connection.default_channel).declare()
        assert raced
        with sqlite3.connect(broker) as db:
            db.execute("DELETE FROM kombu_queue WHERE name = 'evaluation'")
        raced.clear()
        declare_queues(app)
        assert raced  # the race happened again, and the retry found the other worker's row
    finally:
        event.remove(Engine, "before_cursor_execute", the_other_worker_inserts_first)
    with sqlite3.connect(broker) as db:
        assert sorted(name for (name,) in db.execute("SELECT name FROM kombu_queue")) == sorted(app.amqp.queues)
