#!/usr/bin/env bash
# The GPU check in one command: on a machine with a CUDA card and PyTorch already installed (and no network),
# install the project's other wheels from a local folder, then run every GPU test and benchmark within a budget
# (8 minutes) and write one report (bench/gpu.py says what runs).
#
#   make wheels                      # once, where there is network: wheels/ (every dependency but torch)
#   make gpu-check                   # on the GPU machine, wheels/ copied beside the code
#   bash bench/gpu.sh --dry-run      # anywhere: the same steps on the CPU, what needs CUDA skipped
#
# Options: --python PY (the interpreter that has torch; default python3), --wheels DIR (default wheels),
# --out FILE (default out/gpu-check/report.md), --budget SECONDS (default 480), --dry-run.
set -euo pipefail
cd "$(dirname "$0")/.."

python=${PYTHON:-python3}
wheels=wheels
out=out/gpu-check/report.md
budget=480
dry=()
while [ $# -gt 0 ]; do
  case "$1" in
    --python) python=$2; shift 2 ;;
    --wheels) wheels=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --budget) budget=$2; shift 2 ;;
    --dry-run) dry=(--dry-run); shift ;;
    *) echo "bench/gpu.sh: unknown option $1 (see the comment at the top)" >&2; exit 2 ;;
  esac
done

if ! "$python" -c 'import torch' 2>/dev/null; then
  echo "bench/gpu.sh: $python has no torch: install PyTorch (a CUDA build) first, or give --python" >&2
  exit 2
fi
if [ ${#dry[@]} -eq 0 ] && ! "$python" -c 'import sys, torch; sys.exit(0 if torch.cuda.is_available() else 1)'; then
  echo "bench/gpu.sh: torch in $python sees no CUDA device; run on the GPU machine, or give --dry-run" >&2
  exit 2
fi

# The project's other wheels, from the folder only: a virtual environment over the machine's own torch.
if [ -f "$wheels/requirements.txt" ]; then
  venv=.venv-gpu
  "$python" -m venv --system-site-packages "$venv"
  "$venv/bin/python" -m pip install --quiet --no-index --no-deps --find-links "$wheels" -r "$wheels/requirements.txt"
  run_python=$venv/bin/python
  note="$(grep -c . "$wheels/requirements.txt") pinned wheels from $wheels/ into $venv (over $python's torch), no index"
elif [ ${#dry[@]} -gt 0 ]; then
  run_python=$python
  note="none: no $wheels/requirements.txt, so the dry run uses $python as it is"
else
  echo "bench/gpu.sh: no $wheels/requirements.txt: run \`make wheels\` where there is network and copy" \
       "$wheels/ here (docs/deploy.md, \"The GPU check\")" >&2
  exit 2
fi

exec "$run_python" bench/gpu.py --python "$run_python" --out "$out" --budget "$budget" --install-note "$note" "${dry[@]}"
