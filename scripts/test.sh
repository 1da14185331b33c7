#!/usr/bin/env bash
# Set up everything the test suite needs on a fresh machine, then run it (idempotent; `.ci/run` calls this).
#   bash scripts/test.sh            # all tests (core + real ComfyUI host)
#   bash scripts/test.sh -k raster  # extra arguments go to pytest
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip
# Pinned: a bare `torch` pulls a multi-GB build (see ../shared/DESIGN.md §7).
python -m pip install -q torch==2.14.1 torchvision==0.29.1
python -m pip install -q -e ".[test]"
python scripts/install_host.py
GTEX_REQUIRE_HOST=1 python -m pytest -q "$@"
