"""The CPU and the CUDA worker image: one build argument picks the torch build and the worker's kind."""

from __future__ import annotations

import re
import subprocess

import pytest
import yaml

from tests.support.dockerfile import ROOT, instructions

# the pip arguments each build passes before the torch pin (cuda: pip's default index)
BUILDS = {"cpu": ["--index-url", "https://download.pytorch.org/whl/cpu"], "cuda": []}


def _stages() -> dict[str, list[tuple[str, str]]]:
    """Instructions per stage; '' holds those before the first FROM."""
    stages: dict[str, list[tuple[str, str]]] = {"": []}
    current = ""
    for word, args in instructions():
        if word == "FROM":
            current = args.split(" AS ")[-1]
            stages[current] = []
        else:
            stages[current].append((word, args))
    return stages


def _torch_install() -> str:
    return next(args for word, args in _stages()["base"] if word == "RUN" and "torch==" in args)


@pytest.mark.parametrize("build", sorted(BUILDS))
def test_the_torch_build_argument_picks_the_index(build: str):
    # the RUN line itself, with `pip` standing in as a function that prints its arguments
    out = subprocess.run(
        ["bash", "-c", 'pip() { echo "$@"; }; ' + _torch_install()],
        env={"TORCH_BUILD": build, "TORCH_VERSION": "2.13.0", "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert out == ["install", *BUILDS[build], "torch==2.13.0"]


def test_an_unknown_torch_build_fails_the_image_build():
    done = subprocess.run(
        ["bash", "-c", 'pip() { echo "$@"; }; ' + _torch_install()],
        env={"TORCH_BUILD": "cu124", "TORCH_VERSION": "2.13.0", "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    assert done.returncode != 0 and "TORCH_BUILD must be cpu or cuda" in done.stderr


def test_the_build_argument_reaches_both_stages_and_names_the_workers_kind():
    stages = _stages()
    assert ("ARG", "TORCH_BUILD=cpu") in stages[""], "a global default, so that every stage sees the same build"
    assert ("ARG", "TORCH_BUILD") in stages["base"] and ("ARG", "TORCH_BUILD") in stages["worker"]
    assert ("ENV", "NERFSLAM_WORKER_KIND=${TORCH_BUILD}") in stages["worker"]
    text = (ROOT / "Dockerfile").read_text() + (ROOT / "docker-compose.yml").read_text()
    assert "cu124" not in re.sub(r"#.*", "", text), "the cu124 index has no torch 2.13.0"


def test_compose_builds_gpu_workers_with_the_cuda_build_and_cpu_workers_without():
    services = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    for name, service in services.items():
        build = service.get("build") or {}
        kind = (build.get("args") or {}).get("TORCH_BUILD", "cpu")
        if "gpu" in name:
            assert kind == "cuda", name
        else:
            assert kind == "cpu", name


def test_docs_deploy_gives_the_build_commands_of_the_dockerfile():
    header = [line[1:].strip() for line in (ROOT / "Dockerfile").read_text().splitlines() if line.startswith("#  ")]
    commands = [re.sub(r"\s+\(.*\)$", "", line) for line in header if line.startswith("docker build")]
    assert len(commands) == 3
    docs = (ROOT / "docs" / "deploy.md").read_text()
    for command in commands:
        assert re.sub(r"\s+", " ", command) in re.sub(r"\s+", " ", docs), command
