"""requirements/lock.txt (scripts/lock.sh, uv): it pins every direct dependency of pyproject.toml except torch,
each with hashes, and the Makefile and the Dockerfile install from it (the Dockerfile before the code is copied)."""

from __future__ import annotations

import re
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.deploy.dockerfile import ROOT, instructions

LOCK = ROOT / "requirements" / "lock.txt"
INSTALL_LOCK = "pip install --require-hashes -r requirements/lock.txt"


def _pins() -> dict[str, tuple[str, list[str]]]:
    """name -> (version, hashes) of the lock's entries."""
    entries = re.split(r"\n(?=[A-Za-z0-9])", LOCK.read_text())
    pins = {}
    for entry in entries:
        match = re.match(r"([A-Za-z0-9_.\-\[\]]+)==(\S+)", entry)
        if match:
            name = canonicalize_name(match.group(1).split("[")[0])
            pins[name] = (match.group(2), re.findall(r"--hash=sha256:([0-9a-f]{64})", entry))
    return pins


def _direct_dependencies() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    return [Requirement(r) for r in [*project["dependencies"], *extras["service"], *extras["test"]]]


def test_the_lock_pins_every_direct_dependency_but_torch_within_its_range():
    pins = _pins()
    assert len(pins) > 50, "the lock holds too few packages to be the closure of .[service,test]"
    for req in _direct_dependencies():
        name = canonicalize_name(req.name)
        if name == "torch":
            continue
        assert name in pins, f"requirements/lock.txt does not pin {req.name}: run scripts/lock.sh"
        version = pins[name][0]
        assert req.specifier.contains(version, prereleases=True), f"{req.name}=={version} is outside {req}"


def test_the_lock_leaves_torch_out_and_says_why_and_hashes_every_pin():
    pins = _pins()
    assert "torch" not in pins and not any(name.startswith("nvidia-") for name in pins)
    unhashed = [name for name, (_, hashes) in pins.items() if not hashes]
    assert not unhashed, f"pins without a hash (pip's --require-hashes refuses them): {unhashed}"
    header = LOCK.read_text().split("\n", 3)[1]
    assert "bash scripts/lock.sh" in header and "torch is left out" in header


def test_the_dockerfile_installs_the_lock_before_it_copies_the_code():
    steps = instructions()
    lock_step = next(i for i, (word, args) in enumerate(steps) if word == "RUN" and INSTALL_LOCK in args)
    code_step = next(i for i, (word, args) in enumerate(steps) if word == "COPY" and args == "engine engine")
    assert lock_step < code_step
    torch_step = next(i for i, (word, args) in enumerate(steps) if word == "RUN" and "torch==" in args)
    assert torch_step < lock_step, "torch goes first, so the lock's packages find it installed"
    copied_before = [args for word, args in steps[:lock_step] if word == "COPY"]
    assert copied_before == ["requirements/lock.txt requirements/lock.txt"], copied_before
    package = [args for word, args in steps[code_step:] if word == "RUN" and "pip install" in args]
    assert package and all("--no-deps" in args for args in package), "the package must not resolve again"
    assert "requirements" not in (ROOT / ".dockerignore").read_text().split()


def test_the_makefile_installs_the_lock_then_the_package_without_dependencies():
    text = (ROOT / "Makefile").read_text()
    recipe = text.split("$(STAMP):", 1)[1].split("\n\n", 1)[0]
    assert "requirements/lock.txt" in recipe.splitlines()[0], "the install must rerun when the lock changes"
    lines = [line.strip() for line in recipe.splitlines()]
    torch = lines.index("$(BIN)/pip install --quiet torch==2.13.0")
    lock = lines.index(f"$(BIN)/{INSTALL_LOCK.replace('pip install', 'pip install --quiet')}")
    package = lines.index("$(BIN)/pip install --quiet --no-deps -e .")
    assert torch < lock < package
