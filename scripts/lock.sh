#!/usr/bin/env bash
# Rewrites requirements/lock.txt: every package of `.[service,test]` pinned with hashes, resolved on uv's default
# index (PyPI) for the
# images' platform (CPython 3.11, x86_64 Linux with glibc 2.36: Debian bookworm, as here and in python:3.11-slim). Run it after changing pyproject.toml's dependencies:
#   pip install uv && bash scripts/lock.sh
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-uv}
command -v "$UV" >/dev/null || { echo "uv is missing: pip install uv (or UV=/path/to/uv)" >&2; exit 1; }
# The header names this script and says why torch is not in the lock; pip reads the rest.
"$UV" pip compile pyproject.toml --extra service --extra test \
  --override requirements/no-torch.txt \
  --generate-hashes --python-version 3.11 --python-platform x86_64-manylinux_2_36 \
  --quiet \
  --custom-compile-command "bash scripts/lock.sh  # torch is left out (requirements/no-torch.txt): it is \
installed first as torch==2.13.0, the CPU build on CPU machines and PyPI's CUDA build in the GPU image, two \
different files that no single hash fits, and pip's hash mode refuses a line without one" \
  --output-file requirements/lock.txt
