"""`pip install nerfslam-bench` without the service extra serves `nerfslam run | eval | datasets`.

The test makes a fresh virtual environment that holds exactly the distributions the engine's own
requirements pull in (the closure of pyproject's `dependencies`, read from the metadata of the packages
installed here and linked in, so no download), installs this project into it with pip, and runs the
console script there: the service's packages (FastAPI, SQLAlchemy, Celery, ...) are absent.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[2]
SERVICE_ONLY = ("fastapi", "sqlalchemy", "celery", "uvicorn", "alembic", "redis", "psycopg2", "pydantic_settings")


def _closure(requirements: list[str]) -> dict[str, metadata.Distribution]:
    """Installed distributions that `requirements` pull in, without extras."""
    found: dict[str, metadata.Distribution] = {}
    todo = [Requirement(r) for r in requirements]
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        name = canonicalize_name(req.name)
        if name in found:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            continue  # an optional dependency this machine does not have: the engine must not need it
        found[name] = dist
        todo.extend(Requirement(r) for r in dist.requires or [])
    return found


def _link_into(dists: dict[str, metadata.Distribution], site: Path) -> None:
    for dist in dists.values():
        base = Path(dist.locate_file(""))
        tops = {Path(str(f)).parts[0] for f in dist.files or [] if not str(f).startswith("..")}
        for top in tops:
            if top == "__pycache__" or (site / top).exists():
                continue
            (site / top).symlink_to(base / top)


@pytest.fixture(scope="module")
def engine_env(tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("engine-only") / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(
        subprocess.check_output(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], text=True
        ).strip()
    )
    requirements = metadata.distribution("nerfslam-bench").requires or []
    _link_into(_closure([r for r in requirements if "extra ==" not in r]), site)
    # pip and setuptools of this interpreter build and install the project into the other environment
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(python),
            "install",
            "--quiet",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            str(ROOT),
        ],
        check=True,
        env={**os.environ, "PIP_NO_INPUT": "1"},
    )
    return venv


def _run(venv: Path, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}:{env.get('PATH', '')}"
    return subprocess.run(
        [str(venv / "bin" / "nerfslam"), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def test_the_engine_env_has_no_service_package(engine_env, tmp_path):
    python = engine_env / "bin" / "python"
    probe = "import importlib.util, json; print(json.dumps({m: importlib.util.find_spec(m) is not None for m in %r}))"
    found = json.loads(subprocess.check_output([python, "-c", probe % (SERVICE_ONLY,)], cwd=tmp_path, text=True))
    assert not any(found.values()), found
    assert sysconfig.get_paths()["purelib"] not in subprocess.check_output(
        [python, "-c", "import sys; print(sys.path)"], cwd=tmp_path, text=True
    )


@pytest.mark.slow
def test_run_and_eval_work_without_the_service(engine_env, tmp_path):
    helped = _run(engine_env, "--help", cwd=tmp_path)
    assert helped.returncode == 0 and "run" in helped.stdout and "serve" not in helped.stdout.split("options:")[0]
    assert "nerfslam-bench[service]" in helped.stdout
    made = _run(
        engine_env,
        "datasets",
        "synth",
        str(tmp_path / "data"),
        "--kind",
        "lab",
        "--frames",
        "12",
        "--size",
        "48x36",
        "--seed",
        "1",
        "--format",
        "replica",
        cwd=tmp_path,
    )
    assert made.returncode == 0, made.stderr
    sequence = next(p.parent for p in (tmp_path / "data").rglob("traj.txt"))
    cheap = [
        "max_frames=6",
        "mapping.first_iters=5",
        "mapping.iters=2",
        "tracking.iters=2",
        "heldout_frames=1",
        "mesh_voxel_m=0.1",
        "mapping.every=3",
    ]
    ran = _run(
        engine_env,
        "run",
        "--preset",
        "quick",
        *(f"--set={s}" for s in cheap),
        "--dataset",
        str(sequence),
        "--out",
        str(tmp_path / "out"),
        cwd=tmp_path,
    )
    assert ran.returncode == 0, ran.stderr[-2000:]
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["status"] == "succeeded" and metrics["frames"] == 6 and metrics["ate_cm"] is not None
    scored = _run(
        engine_env,
        "eval",
        "--dataset",
        str(sequence),
        "--trajectory",
        str(tmp_path / "out" / "trajectory.txt"),
        "--json",
        str(tmp_path / "eval.json"),
        cwd=tmp_path,
    )
    assert scored.returncode == 0, scored.stderr
    assert json.loads((tmp_path / "eval.json").read_text())["ate_cm"] == pytest.approx(
        metrics["ate_cm"], abs=1e-6
    )  # 9 decimals
