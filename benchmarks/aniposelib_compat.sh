#!/usr/bin/env bash
# Does aniposelib load opticap's rig files and project exactly as opticap does?
#
#   bash benchmarks/aniposelib_compat.sh                     # after `make test` made .venv
#   PYTHON=/path/to/python bash benchmarks/aniposelib_compat.sh
#
# aniposelib pulls in opencv-contrib-python, a second OpenCV package, so it lives in
# its own virtual environment, .venv-aniposelib at the repository root (git-ignored
# by `.venv-*/`), never in the project's. Our own environment ($PYTHON, with opticap
# importable from src/) writes the rig files and our projections to a temporary
# folder; aniposelib's environment reads them back and compares (max difference
# <= 1e-6 px, camera names in rig order). Exit status non-zero on any difference.
# Not part of the test suite: it needs PyPI the first time.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PYTHON="${PYTHON:-.venv/bin/python}"       # the project's environment
BASE_PYTHON="${BASE_PYTHON:-python3}"      # makes aniposelib's environment
ANIPOSE_VENV="${ANIPOSE_VENV:-.venv-aniposelib}"

if ! command -v "$PYTHON" >/dev/null 2>&1; then
    echo "aniposelib_compat: no Python at PYTHON=$PYTHON (run 'make test' first, or set PYTHON)" >&2
    exit 2
fi

if [ ! -x "$ANIPOSE_VENV/bin/python" ]; then
    echo "creating $ANIPOSE_VENV (aniposelib, opencv-contrib-python, numpy) ..."
    "$BASE_PYTHON" -m venv "$ANIPOSE_VENV"
fi
if ! "$ANIPOSE_VENV/bin/python" -c "import aniposelib" >/dev/null 2>&1; then
    "$ANIPOSE_VENV/bin/python" -m pip install --quiet aniposelib numpy
fi

DIR="$(mktemp -d "${TMPDIR:-/tmp}/aniposelib-compat.XXXXXX")"
trap 'rm -rf "$DIR"' EXIT

PYTHONPATH="$ROOT/src${PYTHONPATH:+:$PYTHONPATH}" \
    "$PYTHON" benchmarks/aniposelib_compat.py write "$DIR"
# -I: aniposelib's interpreter sees neither PYTHONPATH nor the user's site-packages.
"$ANIPOSE_VENV/bin/python" -I benchmarks/aniposelib_compat.py check "$DIR"
