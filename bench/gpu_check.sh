#!/usr/bin/env bash
# The engine on a CUDA GPU (or the CPU), in one short script: installs what it needs, runs
# bench/engine_speed.py at the paper preset for every F, then one 200-frame synthetic lab sequence at the
# paper preset (`nerfslam datasets synth` + `nerfslam run`), and prints the tables. docs/benchmarks.md.
#
#   bench/gpu_check.sh                      # CUDA: a fresh venv with torch from PyPI and `pip install -e .`
#   bench/gpu_check.sh --device cpu         # the same on the CPU (CI keeps the script working)
#   bench/gpu_check.sh --device cpu --tiny --python .venv/bin/python   # minutes, no install: a smoke run
#
# Options: --device cuda|cpu (default cuda); --python PY: use this interpreter, install nothing;
# --against REV: also time the engine of REV (needs a git checkout); --frames N: the long sequence
# (default 200); --tiny: a tiny budget everywhere (Dense only, few frames and steps), to check the script runs.
set -euo pipefail

DEVICE=cuda
PYTHON=""
AGAINST=""
FRAMES=200
TINY=0
while [[ $# -gt 0 ]]; do
    case "$1" in
        --device) DEVICE="$2"; shift 2 ;;
        --python) PYTHON="$2"; shift 2 ;;
        --against) AGAINST="$2"; shift 2 ;;
        --frames) FRAMES="$2"; shift 2 ;;
        --tiny) TINY=1; shift ;;
        -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
        *) echo "gpu_check.sh: unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done
case "$DEVICE" in cuda|cpu) ;; *) echo "gpu_check.sh: --device must be cuda or cpu, got '$DEVICE'" >&2; exit 2 ;; esac

cd "$(dirname "$0")/.."
if [[ -z "$PYTHON" ]]; then
    VENV="${TMPDIR:-/tmp}/nerfslam-gpu-check-venv"  # outside the checkout: nothing for git to see
    python3 -m venv "$VENV"
    PYTHON="$VENV/bin/python"
    "$PYTHON" -m pip install --quiet --upgrade pip
    "$PYTHON" -m pip install --quiet torch  # the PyPI wheel for Linux carries CUDA
    "$PYTHON" -m pip install --quiet -e .
fi
NERFSLAM="$(dirname "$PYTHON")/nerfslam"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"

"$PYTHON" - "$DEVICE" <<'EOF'
import sys, torch
print(f"torch {torch.__version__}, CUDA available: {torch.cuda.is_available()}"
      + (f", {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ""))
if sys.argv[1] == "cuda" and not torch.cuda.is_available():
    sys.exit("gpu_check.sh: --device cuda but torch sees no CUDA device (use --device cpu)")
EOF

SPEED_ARGS=(--device "$DEVICE")
RUN_SET=(--set "device=$DEVICE" --set heldout_frames=0)
if [[ "$TINY" == 1 ]]; then
    SPEED_ARGS+=(--fields Dense --frames 6 --first-iters 2)
    FRAMES=6
    RUN_SET+=(--set mapping.first_iters=5 --set tracking.iters=2 --set mapping.iters=2 --set mesh_voxel_m=0.25)
fi
if [[ -n "$AGAINST" ]]; then
    SPEED_ARGS+=(--against "$AGAINST")
fi

echo "== bench/engine_speed.py, paper preset, every F =="
"$PYTHON" bench/engine_speed.py "${SPEED_ARGS[@]}"

echo "== one ${FRAMES}-frame synthetic lab sequence, paper preset =="
WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
"$NERFSLAM" datasets synth "$WORK/data" --kind lab --frames "$FRAMES" --size 320x240 --seed 0 >/dev/null
DATASET="$(find "$WORK/data" -maxdepth 1 -mindepth 1 -type d -name 'synth_lab_*' | head -n 1)"
START=$(date +%s)
"$NERFSLAM" run --preset paper "${RUN_SET[@]}" --dataset "$DATASET" --out "$WORK/run"
echo "wall time of the ${FRAMES}-frame run: $(( $(date +%s) - START )) s on $DEVICE"
