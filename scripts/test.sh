#!/usr/bin/env bash
# Set up everything the test suite needs on a fresh machine, lint, then run it (idempotent; `.ci/run` calls this).
#   bash scripts/test.sh            # all tests (core + real ComfyUI host)
#   bash scripts/test.sh -k raster  # extra arguments go to pytest
#   GTEX_SKIP_BROWSER=1 bash scripts/test.sh   # without the headless-Chromium UI tests
set -euo pipefail
cd "$(dirname "$0")/.."
step() { echo "[test.sh] $1 at ${SECONDS} s"; }  # CI has a time limit: its log says where the set-up time goes
# Set-up steps that wait on the network or the disk run beside the ones that use the CPU (CI has a time limit):
# `in_background NAME CMD...` starts one with its output in .host/NAME.log; `finish NAME` waits for it and fails
# with its log when it failed.
declare -A BG_PIDS
in_background() {
  local name=$1
  shift
  mkdir -p .host
  "$@" > ".host/$name.log" 2>&1 &
  BG_PIDS[$name]=$!
}
finish() {
  if ! wait "${BG_PIDS[$1]}"; then
    cat ".host/$1.log" >&2
    echo "[test.sh] $1 failed (log above, kept in .host/$1.log)" >&2
    exit 1
  fi
  step "$1 ready"
}
. scripts/venv.sh
step "venv and torch ready"
python -m pip install -q -e ".[test,browser]"
step "package installed"
if [ "${GTEX_SKIP_BROWSER:-0}" = 1 ]; then
  export GTEX_REQUIRE_BROWSER=0
else
  bash scripts/install_browser.sh  # before the glTF tools: both may need apt-get, which takes one lock
  export GTEX_REQUIRE_BROWSER=1
fi
step "browser ready"
in_background gltf-tools bash scripts/install_gltf_tools.sh
export GTEX_REQUIRE_GLTF_TOOLS=1
python scripts/install_host.py
step "host installed"
# The full-size real-format model files of tests/host/test_real_checkpoints.py (a no-op when built)
in_background real-format-models python -m comfyui_genesistex.headless.testing.real_format_models \
  --comfyui .host/comfyui --out "${GTEX_REAL_MODELS_DIR:-.host/real_format_models}"
bash scripts/lint.sh
step "lint passed"
finish gltf-tools
finish real-format-models
export GTEX_REQUIRE_HOST=1
# --durations: CI has a time limit; its log names the slowest tests
if [ $# -gt 0 ]; then  # a chosen part of the suite: one pytest
  python -m pytest -q --durations=10 "$@"
  exit
fi
# The whole suite as two pytest processes side by side on a 2-core machine: tests/core (no ComfyUI; one torch
# thread) beside the rest, whose in-process engine runs one torch thread too (tests/host/conftest.py) and whose
# command-line runs use both cores in turn. Nothing is shared between the two: tests/core uses neither the
# ComfyUI installation nor its folders.
OMP_NUM_THREADS=1 python -m pytest -q --durations=10 -p no:cacheprovider tests/core > .host/pytest-core.log 2>&1 &
core=$!
rest=0
python -m pytest -q --durations=10 --ignore=tests/core || rest=$?
core_rc=0
wait "$core" || core_rc=$?
echo "[test.sh] tests/core (run beside the rest; its output):"
cat .host/pytest-core.log
step "tests finished (tests/core: exit ${core_rc}, the rest: exit ${rest})"
[ "$rest" = 0 ] && [ "$core_rc" = 0 ]
