#!/usr/bin/env bash
# The main job on a fresh machine: venv, torch (CPU), this package, a ComfyUI to run in (the test host in
# .host/comfyui, unless --comfyui or $COMFYUI_PATH names yours), then the full shipped pipeline on the bundled
# mesh with tiny random-weight models (no downloads). Extra arguments go to `python -m comfyui_genesistex demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/venv.sh
python -m pip install -q -e .
if [ -z "${COMFYUI_PATH:-}" ] && [[ " $* " != *" --comfyui "* ]]; then
  python scripts/install_host.py
fi
exec python -m comfyui_genesistex demo "$@"
