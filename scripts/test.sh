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
# Two ComfyUIs: today's (v0.3.75, .host/comfyui), which every test runs on, and the oldest supported (the March
# 2024 engine, .host/comfyui-2024), which the tests marked every_host run on too (the CLI, the shipped workflows,
# the paper pipeline, the engine itself).
python scripts/install_host.py
step "hosts installed"
export GTEX_COMFYUI_PATH="${GTEX_COMFYUI_PATH:-$PWD/.host/comfyui}"
OLDEST_HOST="$PWD/.host/comfyui-2024"
# The full-size real-format model files of tests/host/test_real_checkpoints.py (a no-op when built)
in_background real-format-models python -m comfyui_genesistex.headless.testing.real_format_models \
  --comfyui "$GTEX_COMFYUI_PATH" --out "${GTEX_REAL_MODELS_DIR:-.host/real_format_models}"
bash scripts/lint.sh
step "lint passed"
finish gltf-tools
finish real-format-models
export GTEX_REQUIRE_HOST=1
export GTEX_REQUIRE_RAY=1  # tests/cluster: Ray comes with the test extra
# --durations: CI has a time limit; its log names the slowest tests
if [ $# -gt 0 ]; then  # a chosen part of the suite: one pytest, on today's host (GTEX_COMFYUI_PATH=... for another)
  python -m pytest -q --durations=10 "$@"
  exit
fi
# The whole suite as two lines of pytest processes side by side on a 2-core machine, each with one torch thread,
# its subprocesses and servers too (two threads of one process on a core the other keeps busy made every op several
# times slower): tests/host on today's host (the in-process engine and the command-line runs; and any folder not
# named below) beside tests/core (no ComfyUI), the tests that start ComfyUI servers of their own (tests/remote,
# tests/browser; today's host) and then the every_host tests on the oldest host: the two lines take about as long.
# Nothing is shared between them: each host's tests use that installation's own folders.
export OMP_NUM_THREADS=1
beside_line() {
  local rc=0
  python -m pytest -q --durations=10 -p no:cacheprovider tests/core tests/remote tests/browser || rc=$?
  echo "[test.sh] the every_host tests on the oldest host ($OLDEST_HOST) at ${SECONDS} s"
  GTEX_COMFYUI_PATH="$OLDEST_HOST" python -m pytest -q --durations=10 -p no:cacheprovider -m every_host \
    tests/host || rc=$?
  return "$rc"
}
beside_line > .host/pytest-beside.log 2>&1 &
beside=$!
host_rc=0
python -m pytest -q --durations=10 --ignore=tests/core --ignore=tests/remote --ignore=tests/browser || host_rc=$?
beside_rc=0
wait "$beside" || beside_rc=$?
echo "[test.sh] tests/core, tests/remote, tests/browser and the oldest host's tests (run beside tests/host):"
cat .host/pytest-beside.log
step "tests finished (tests/host: exit ${host_rc}; tests/core, remote, browser, oldest host: exit ${beside_rc})"
[ "$host_rc" = 0 ] && [ "$beside_rc" = 0 ]
