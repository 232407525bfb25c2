"""docker-compose.yml and Dockerfile, checked by structure (no Docker engine runs here)."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]


def _compose() -> dict:
    return yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _targets(volumes: list[str]) -> set[str]:
    """Container paths of `source:target[:mode]` mounts (sources may hold `${VAR:-default}`)."""
    return {next(part for part in v.split(":") if part.startswith("/")) for v in volumes}


def test_compose_has_the_services_with_health_checks_and_ordering():
    services = _compose()["services"]
    assert {"postgres", "redis", "migrate", "api", "worker", "worker-gpu0"} <= set(services)
    for name in ("postgres", "redis", "api", "worker", "worker-gpu0"):
        assert services[name]["healthcheck"]["test"], f"{name} has no health check"
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])
    assert services["migrate"]["command"] == ["nerfslam", "db", "upgrade"]
    assert services["migrate"]["restart"] == "no"
    for name in ("api", "worker"):
        deps = services[name]["depends_on"]
        assert deps["postgres"]["condition"] == "service_healthy"
        assert deps["redis"]["condition"] == "service_healthy"
        assert deps["migrate"]["condition"] == "service_completed_successfully"


def test_compose_workers_scale_and_share_the_volumes():
    compose = _compose()
    services = compose["services"]
    worker = services["worker"]
    # --scale worker=N needs no fixed container name and no host port
    assert "container_name" not in worker and "ports" not in worker
    mounts = _targets(worker["volumes"])
    assert mounts == {"/data", "/artifacts", "/datasets"}
    assert _targets(services["api"]["volumes"]) == mounts
    assert {"pgdata", "data", "artifacts"} <= set(compose["volumes"])
    env = worker["environment"]
    assert env["NERFSLAM_DATABASE_URL"].startswith("postgresql://") and env["NERFSLAM_BROKER_URL"].startswith(
        "redis://"
    )
    # one settings block for every process; each adds only its role's settings
    shared = {k: v for k, v in compose["x-service-env"].items()}
    for name in ("api", "worker", "worker-gpu0"):
        env = services[name]["environment"]
        assert {k: env[k] for k in shared} == shared, name
        assert set(env) - set(shared) <= {
            "NERFSLAM_DEFAULT_HARDWARE",
            "NERFSLAM_WORKER_KIND",
            "NERFSLAM_WORKER_THREADS",
        }
    gpu = services["worker-gpu0"]
    assert "gpu" in gpu["profiles"]
    assert gpu["deploy"]["resources"]["reservations"]["devices"][0]["capabilities"] == ["gpu"]
    assert _targets(gpu["volumes"]) == mounts


def test_dockerfile_targets_and_commands():
    text = (ROOT / "Dockerfile").read_text()
    stages = re.findall(r"^FROM \S+ AS (\w+)", text, flags=re.M)
    assert stages == ["base", "api", "worker"]
    assert 'torch==${TORCH_VERSION}"' in text and "ARG TORCH_BUILD=cpu" in text
    cmds = re.findall(r"^CMD (.+)$", text, flags=re.M)
    assert '"serve"' in cmds[0] and '"--no-worker"' in cmds[0]
    assert '"worker.celery_app", "worker"' in cmds[1] and '"-c", "1"' in cmds[1]
    assert text.count("HEALTHCHECK") == 2
    copied = set(re.findall(r"^COPY (\w+) \1$", text, flags=re.M))
    assert copied == {"engine", "server", "worker", "web", "migrations"}
    assert (ROOT / ".dockerignore").read_text().splitlines()[:2] == [".git", ".venv"]
