"""The Debian packages of every shared library that the installed open3d and torch wheels load and do not ship,
derived from `readelf -d` (NEEDED) of their native libraries and `dpkg -S` on this machine, must be installed by
the Dockerfile and by scripts/system-deps.sh --runtime (what `make` runs)."""

from __future__ import annotations

import functools
import importlib.metadata
import re
import shutil
import subprocess
from pathlib import Path

from tests.support.dockerfile import ROOT, apt_packages, shell_array

WHEELS = ("open3d", "torch")
# python:3.11-slim has glibc, libstdc++ and libgcc already (python itself links them)
BASE_IMAGE_PACKAGES = {"libc6", "libstdc++6", "libgcc-s1"}
# open3d's ML plugins, loaded only by `import open3d.ml.torch` / `open3d.ml.tf`: they need a CUDA torch or
# TensorFlow (libraries of other wheels); the engine imports neither (checked below)
OPTIONAL_PLUGINS = {"open3d_torch_ops.so", "open3d_tf_ops.so"}
KNOWN = {"libusb-1.0-0", "libgl1", "libegl1", "libx11-6"}  # what libOpen3D.so is known to need


def _native_libraries(dist: str) -> list[Path]:
    files = importlib.metadata.files(dist) or []
    return [Path(str(f.locate())) for f in files if re.search(r"\.so(\.|$)", f.name)]


def _needed(library: Path) -> list[str]:
    out = subprocess.run(["readelf", "-d", str(library)], capture_output=True, text=True, check=True).stdout
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out)


def _ldconfig() -> dict[str, str]:
    out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, check=True).stdout
    found: dict[str, str] = {}
    for line in out.splitlines()[1:]:
        name, _, path = line.strip().partition(" => ")
        soname = name.split(" ", 1)[0]
        # the first entry of the machine's own word size (ldconfig lists 32-bit copies as "libc6" only)
        if "64" in name.rpartition("(")[2]:
            found.setdefault(soname, path)
    return found


def _package_of(path: str) -> str | None:
    """The Debian package owning `path`, trying the /usr-merged spellings dpkg may have recorded."""
    real = str(Path(path).resolve())
    candidates = {path, real}
    for p in list(candidates):
        candidates.add(p.removeprefix("/usr") if p.startswith("/usr/") else "/usr" + p)
    for candidate in sorted(candidates):
        done = subprocess.run(["dpkg", "-S", candidate], capture_output=True, text=True)
        if done.returncode == 0:
            return done.stdout.split(":", 1)[0]
    return None


@functools.cache
def required_packages() -> dict[str, set[str]]:
    """Debian package -> the sonames that need it."""
    for tool in ("readelf", "ldconfig", "dpkg"):
        assert shutil.which(tool), f"{tool} is missing (Debian: binutils, libc-bin, dpkg)"
    every = [lib for dist in WHEELS for lib in _native_libraries(dist)]
    assert every, f"no native library found in the installed {WHEELS} wheels"
    shipped = {lib.name for lib in every}
    libraries = [lib for lib in every if lib.name not in OPTIONAL_PLUGINS]
    system = _ldconfig()
    packages: dict[str, set[str]] = {}
    unresolved = []
    for lib in libraries:
        for soname in _needed(lib):
            if soname in shipped:
                continue
            path = system.get(soname)
            package = _package_of(path) if path else None
            if package is None:
                unresolved.append(f"{soname} (needed by {lib.name})")
                continue
            if package not in BASE_IMAGE_PACKAGES:
                packages.setdefault(package, set()).add(soname)
    assert not unresolved, "libraries the wheels load that no Debian package on this machine provides: " + ", ".join(
        unresolved
    )
    return packages


def test_the_derivation_finds_what_open3d_is_known_to_need():
    assert set(required_packages()) >= KNOWN


def test_the_dockerfile_and_system_deps_install_every_required_package():
    required = required_packages()
    listed = {
        "Dockerfile (apt-get install)": apt_packages(),
        "scripts/system-deps.sh (RUNTIME_PACKAGES)": set(
            shell_array(ROOT / "scripts/system-deps.sh", "RUNTIME_PACKAGES")
        ),
    }
    for where, names in listed.items():
        missing = {pkg: sorted(sonames) for pkg, sonames in required.items() if pkg not in names}
        assert not missing, f"{where} misses {missing}"


def test_the_makefile_installs_the_runtime_list():
    assert "bash scripts/system-deps.sh --runtime" in (ROOT / "Makefile").read_text()


def test_the_engine_does_not_import_open3ds_ml_plugins():
    users = [str(p) for p in (ROOT / "engine").rglob("*.py") if "open3d.ml" in p.read_text()]
    assert not users, f"these import open3d.ml, whose plugins the images do not provide for: {users}"
