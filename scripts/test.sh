#!/usr/bin/env bash
# Set up everything the test suite needs on a fresh machine, lint, then run it (idempotent; `.ci/run` calls this).
#   bash scripts/test.sh            # all tests (core + real ComfyUI host)
#   bash scripts/test.sh -k raster  # extra arguments go to pytest
#   GTEX_SKIP_BROWSER=1 bash scripts/test.sh   # without the headless-Chromium UI tests
set -euo pipefail
cd "$(dirname "$0")/.."
step() { echo "[test.sh] $1 at ${SECONDS} s"; }  # CI has a time limit: its log says where the set-up time goes
. scripts/venv.sh
step "venv and torch ready"
python -m pip install -q -e ".[test,browser]"
step "package installed"
python scripts/install_host.py
step "host installed"
if [ "${GTEX_SKIP_BROWSER:-0}" = 1 ]; then
  export GTEX_REQUIRE_BROWSER=0
else
  bash scripts/install_browser.sh
  export GTEX_REQUIRE_BROWSER=1
fi
step "browser ready"
bash scripts/install_gltf_tools.sh
export GTEX_REQUIRE_GLTF_TOOLS=1
step "glTF tools ready"
bash scripts/lint.sh
step "lint passed"
# --durations: CI has a time limit; its log names the slowest tests
GTEX_REQUIRE_HOST=1 python -m pytest -q --durations=10 "$@"
