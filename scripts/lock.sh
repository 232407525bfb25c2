#!/usr/bin/env bash
# Rewrites the two hashed locks, resolved on uv's default index (PyPI) for the images' platform (CPython 3.11,
# x86_64 Linux with glibc 2.36: Debian bookworm, as here and in python:3.11-slim):
#   requirements/runtime.txt  `.[service]`: the engine and the service, what `make demo` and the images install
#   requirements/test.txt     `-r runtime.txt` and only what `.[test]` adds on top (pytest, playwright, evo, ...),
#                             resolved with the runtime's pins as constraints, installed by `make test`/`make check`
# Run it after changing pyproject.toml's dependencies:
#   pip install uv && bash scripts/lock.sh
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-uv}
command -v "$UV" >/dev/null || { echo "uv is missing: pip install uv (or UV=/path/to/uv)" >&2; exit 1; }
TORCH_NOTE="torch is left out (requirements/no-torch.txt): it is installed first as torch==2.13.0, the CPU build \
on CPU machines and PyPI's CUDA build in the GPU image, two different files that no single hash fits, and pip's \
hash mode refuses a line without one"
compile() {
  "$UV" pip compile pyproject.toml --override requirements/no-torch.txt \
    --generate-hashes --python-version 3.11 --python-platform x86_64-manylinux_2_36 --quiet \
    --custom-compile-command "bash scripts/lock.sh  # $TORCH_NOTE" "$@"
}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
# uv keeps the versions an existing output file pins where they still fit: a rerun moves only what must move
touch requirements/runtime.txt requirements/test.txt
cat requirements/runtime.txt requirements/test.txt | grep -v '^-r ' >"$work/full.txt"
compile --extra service --output-file requirements/runtime.txt
# the runtime's pins without their hashes, as constraints: the test tools must fit the runtime, not move it
grep -E '^[A-Za-z0-9]' requirements/runtime.txt | sed 's/ *\\$//' >"$work/runtime-pins.txt"
compile --extra service --extra test --constraint "$work/runtime-pins.txt" --output-file "$work/full.txt"
# keep the header, then `-r runtime.txt`, then only the entries the runtime lock does not hold
python3 - requirements/runtime.txt "$work/full.txt" requirements/test.txt <<'PY'
import re
import sys

runtime, full, out = (open(p).read() if i < 2 else p for i, p in enumerate(sys.argv[1:]))
name = lambda entry: re.match(r"[A-Za-z0-9_.\-]+", entry).group(0).lower().replace("_", "-")
entries = lambda text: re.split(r"\n(?=[A-Za-z0-9])", text)
runtime_names = {name(e) for e in entries(runtime)[1:]}
header, *pins = entries(full)
extra = [e for e in pins if name(e) not in runtime_names]
with open(out, "w") as f:
    f.write(header.rstrip("\n") + "\n# the runtime lock first; below it, only what the test toolchain adds\n-r runtime.txt\n")
    f.write("\n".join(e.rstrip("\n") for e in extra) + "\n")
PY
