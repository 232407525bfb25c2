"""A fresh virtual environment with plugin packages installed by pip, as an operator installs them: it sees the
project's environment (a .pth file adds its site-packages, so nothing is downloaded) and nothing of the tree's
examples/ but what pip installed."""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples" / "plugins"

# a plugin whose builder raises: the error must name it and its package, and nothing may be stored
RAISING_PLUGIN = {
    "pyproject.toml": """\
[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "nerfslam-raises"
version = "0.2.0"

[project.entry-points."nerfslam.fields"]
raises = "nerfslam_raises:RAISES"

[tool.setuptools]
packages = ["nerfslam_raises"]
""",
    "nerfslam_raises/__init__.py": """\
from typing import Literal

from engine.fields.config import FieldConfigBase
from engine.plugins import FieldPlugin


class RaisesConfig(FieldConfigBase):
    type: Literal["raises"] = "raises"


def build(cfg, bound):
    raise ValueError("this F refuses every box")


RAISES = FieldPlugin(type="raises", label="Raises", citation="a test of the registry", config=RaisesConfig, build=build)
""",
}


def write_package(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


def plugin_env(dest: Path, packages: list[Path]) -> Path:
    """The python of a new venv at `dest` over the project's environment, with `packages` (source folders)
    installed by pip; copies are built, so pip leaves no build folder in the tree."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(dest)], check=True)
    python = dest / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    project = sysconfig.get_paths()["purelib"]
    Path(purelib, "_nerfslam_project.pth").write_text(f"import site; site.addsitedir({project!r})\n")
    copies = []
    for package in packages:
        copy = dest.parent / f"src-{package.name}"
        shutil.copytree(package, copy, ignore=shutil.ignore_patterns("build", "*.egg-info"))
        copies.append(str(copy))
    subprocess.run(
        [str(python), "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--no-index", *copies],
        check=True,
    )
    return python


def nerfslam(python: Path | str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """`nerfslam ARGS` under that python."""
    return subprocess.run(
        [str(python), "-m", "engine.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )
