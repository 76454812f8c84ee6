#!/usr/bin/env bash
# Creates (or reuses) the project-local Python environment of the SGM benchmark: .venvs/bench with
# numpy and opencv-python-headless from PyPI. Idempotent: a second run only checks the imports.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
venv="$root/.venvs/bench"
python="${PYTHON:-python3}"
if [ ! -x "$venv/bin/python" ]; then
    echo "creating $venv" >&2
    "$python" -m venv "$venv"
fi
if ! "$venv/bin/python" -c 'import cv2, numpy' 2>/dev/null; then
    "$venv/bin/python" -m pip install --quiet --upgrade pip
    "$venv/bin/python" -m pip install --quiet numpy opencv-python-headless
fi
"$venv/bin/python" -c 'import cv2, numpy; print("bench venv ok: opencv", cv2.__version__, "numpy", numpy.__version__)'
