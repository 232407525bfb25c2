"""The two hashed locks (scripts/lock.sh, uv): requirements/runtime.txt pins the engine's and the service's
dependencies, requirements/test.txt adds the test toolchain on top of it. `make demo` and the images install the
runtime lock only; `make check` and `make test` install both. torch is in neither (installed first, CPU or CUDA)."""

from __future__ import annotations

import re
import tomllib

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.support.dockerfile import ROOT, instructions

RUNTIME = ROOT / "requirements" / "runtime.txt"
TESTS = ROOT / "requirements" / "test.txt"
INSTALL_RUNTIME = "pip install --require-hashes -r requirements/runtime.txt"
INSTALL_TESTS = "pip install --require-hashes -r requirements/test.txt"


def _pins(path) -> dict[str, tuple[str, list[str]]]:
    """name -> (version, hashes) of a lock's entries."""
    entries = re.split(r"\n(?=[A-Za-z0-9])", path.read_text())
    pins = {}
    for entry in entries:
        match = re.match(r"([A-Za-z0-9_.\-\[\]]+)==(\S+)", entry)
        if match:
            name = canonicalize_name(match.group(1).split("[")[0])
            pins[name] = (match.group(2), re.findall(r"--hash=sha256:([0-9a-f]{64})", entry))
    return pins


def _extras() -> tuple[list[Requirement], list[Requirement]]:
    """(the runtime's direct dependencies: the package's and the service extra's, the test extra's)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    runtime = [Requirement(r) for r in [*project["dependencies"], *extras["service"]]]
    return runtime, [Requirement(r) for r in extras["test"]]


def _assert_pinned_within_range(requirements: list[Requirement], pins: dict, lock: str) -> None:
    for req in requirements:
        name = canonicalize_name(req.name)
        if name == "torch":
            continue
        assert name in pins, f"{lock} does not pin {req.name}: run scripts/lock.sh"
        version = pins[name][0]
        assert req.specifier.contains(version, prereleases=True), f"{req.name}=={version} is outside {req}"


def test_the_runtime_lock_pins_every_runtime_dependency_but_torch_within_its_range():
    runtime, _ = _extras()
    pins = _pins(RUNTIME)
    assert len(pins) > 50, "the runtime lock holds too few packages to be the closure of .[service]"
    _assert_pinned_within_range(runtime, pins, "requirements/runtime.txt")


def test_the_test_lock_is_the_runtime_lock_plus_the_test_toolchain_and_nothing_twice():
    _, tools = _extras()
    runtime, tests = _pins(RUNTIME), _pins(TESTS)
    lines = [line for line in TESTS.read_text().splitlines() if line.strip() and not line.startswith("#")]
    assert lines[0] == "-r runtime.txt", "the test lock installs the runtime lock first, at its pins"
    assert not set(runtime) & set(tests), f"pinned in both locks: {sorted(set(runtime) & set(tests))}"
    _assert_pinned_within_range(tools, {**runtime, **tests}, "requirements/test.txt")


def test_no_test_tool_is_in_the_runtime_lock():
    _, tools = _extras()
    runtime = _pins(RUNTIME)
    # the test extra's packages and what only they pull in (evo's plotting stack, moto's AWS emulation, ...)
    for name in [canonicalize_name(r.name) for r in tools] + ["matplotlib", "pandas", "boto3", "botocore"]:
        assert name not in runtime, f"{name} is a test tool: it belongs in requirements/test.txt, not the runtime"
    assert "evo" in _pins(TESTS), "evo (GPLv3) is the test lock's, where the evaluation is checked against it"


def test_the_locks_leave_torch_out_and_say_why_and_hash_every_pin():
    for lock in (RUNTIME, TESTS):
        pins = _pins(lock)
        assert "torch" not in pins and not any(name.startswith("nvidia-") for name in pins), lock.name
        unhashed = [name for name, (_, hashes) in pins.items() if not hashes]
        assert not unhashed, f"{lock.name}: pins without a hash (pip's --require-hashes refuses them): {unhashed}"
        header = lock.read_text().split("\n", 3)[1]
        assert "bash scripts/lock.sh" in header and "torch is left out" in header, lock.name


def test_the_images_install_the_runtime_lock_only_and_before_they_copy_the_code():
    steps = instructions()
    lock_step = next(i for i, (word, args) in enumerate(steps) if word == "RUN" and INSTALL_RUNTIME in args)
    code_step = next(i for i, (word, args) in enumerate(steps) if word == "COPY" and args == "engine engine")
    assert lock_step < code_step
    torch_step = next(i for i, (word, args) in enumerate(steps) if word == "RUN" and "torch==" in args)
    assert torch_step < lock_step, "torch goes first, so the lock's packages find it installed"
    copied_before = [args for word, args in steps[:lock_step] if word == "COPY"]
    assert copied_before == ["requirements/runtime.txt requirements/runtime.txt"], copied_before
    package = [args for word, args in steps[code_step:] if word == "RUN" and "pip install" in args]
    assert package and all("--no-deps" in args for args in package), "the package must not resolve again"
    # every install of the image: torch, the runtime lock, the package without dependencies; no test tool
    installs = [args for word, args in steps if word == "RUN" and "pip install" in args]
    assert len(installs) == 3, installs
    text = " ".join(args for word, args in steps)
    assert "test.txt" not in text and "[test]" not in text and "lock.txt" not in text
    assert "requirements" not in (ROOT / ".dockerignore").read_text().split()


def _recipe(text: str, target: str) -> tuple[str, list[str]]:
    """(the prerequisites line of a Makefile target, its recipe's lines)."""
    block = text.split(f"\n{target}:", 1)[1].split("\n\n", 1)[0]
    first, *lines = block.splitlines()
    return first, [line.strip() for line in lines]


def test_the_makefile_installs_the_runtime_for_the_demo_and_the_test_lock_on_top_for_the_tests():
    text = (ROOT / "Makefile").read_text()
    prerequisites, runtime = _recipe(text, "$(RUNTIME)")
    assert "requirements/runtime.txt" in prerequisites, "the install must rerun when the lock changes"
    torch = runtime.index("$(BIN)/pip install --quiet torch==2.13.0")
    lock = runtime.index(f"$(BIN)/{INSTALL_RUNTIME.replace('pip install', 'pip install --quiet')}")
    package = runtime.index("$(BIN)/pip install --quiet --no-deps -e .")
    assert torch < lock < package and "$(BIN)/pip check" in runtime
    assert not any("test.txt" in line for line in runtime)
    prerequisites, tools = _recipe(text, "$(TOOLS)")
    assert prerequisites.split() == ["$(RUNTIME)", "requirements/test.txt"]
    assert f"$(BIN)/{INSTALL_TESTS.replace('pip install', 'pip install --quiet')}" in tools
    assert "$(BIN)/pip check" in tools
    assert _recipe(text, "demo")[0].split() == ["$(RUNTIME)"], "make demo installs no test tool"
    assert _recipe(text, "check")[0].split() == ["$(TOOLS)"] and _recipe(text, "test")[0].split() == ["check"]
    assert "-n $(PYTEST_JOBS)" in " ".join(_recipe(text, "test")[1]), "make test runs the suite on every core"
