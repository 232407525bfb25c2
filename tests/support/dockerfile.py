"""The Dockerfile, read as instructions (continuation lines joined), and the shell lists the tests compare."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def instructions(path: Path = ROOT / "Dockerfile") -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) in file order, comments dropped and `\\` continuations joined."""
    out: list[tuple[str, str]] = []
    pending = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not pending and (not line or line.startswith("#")):
            continue
        if line.startswith("#"):  # a comment inside a continued instruction
            continue
        if line.endswith("\\"):
            pending += line[:-1] + " "
            continue
        pending += line
        word, _, rest = pending.partition(" ")
        out.append((word.upper(), rest.strip()))
        pending = ""
    return out


def apt_packages(path: Path = ROOT / "Dockerfile") -> set[str]:
    """Every package named by an `apt-get install` in a RUN instruction."""
    packages: set[str] = set()
    for word, args in instructions(path):
        if word != "RUN":
            continue
        for command in re.split(r"&&|;", args):
            tokens = shlex.split(command)
            if tokens[:2] == ["apt-get", "install"]:
                packages |= {t for t in tokens[2:] if not t.startswith("-")}
    return packages


def shell_array(path: Path, name: str) -> list[str]:
    """The words of a bash array assignment `NAME=(a b c)`."""
    match = re.search(rf"^{name}=\(([^)]*)\)", path.read_text(), flags=re.M)
    assert match, f"{path.name} has no {name}=(...) array"
    return shlex.split(match.group(1))
