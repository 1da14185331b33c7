#!/usr/bin/env bash
# Test-only glTF clients (never needed at run time), under .host/ (git-ignored); idempotent:
#   the Khronos glTF Validator from the npm registry (.host/gltf-validator), run with Node;
#   gltf-transform's command line from the npm registry (.host/gltf-transform): the tests compress and quantize
#   files with it, as users' pipelines do;
#   Blender as a Python module from PyPI, in a virtual environment of its own (.host/bpy: its wheel pins its own
#   numpy and needs CPython 3.11; where no wheel exists for this Python, the Blender tests say so and skip).
set -euo pipefail
cd "$(dirname "$0")/.."
VALIDATOR_VERSION=2.0.0-dev.3.10
GLTF_TRANSFORM_VERSION=4.5.1
BPY_VERSION=5.0.1
if ! command -v node > /dev/null || ! command -v npm > /dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm > /dev/null
  else
    echo "install_gltf_tools.sh: Node.js and npm are needed for the glTF Validator" >&2
    exit 1
  fi
fi
if [ ! -f .host/gltf-validator/node_modules/gltf-validator/package.json ]; then
  mkdir -p .host/gltf-validator
  npm install --prefix .host/gltf-validator --no-audit --no-fund --silent "gltf-validator@${VALIDATOR_VERSION}"
fi
if [ ! -f .host/gltf-transform/node_modules/@gltf-transform/cli/package.json ]; then
  mkdir -p .host/gltf-transform
  npm install --prefix .host/gltf-transform --no-audit --no-fund --silent \
    "@gltf-transform/cli@${GLTF_TRANSFORM_VERSION}"
fi
PY=${PYTHON:-python3}
if [ ! -x .host/bpy/bin/python ] || ! .host/bpy/bin/python -c "import bpy" 2> /dev/null; then
  if "$PY" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    rm -rf .host/bpy
    "$PY" -m venv .host/bpy
    .host/bpy/bin/python -m pip install -q "bpy==${BPY_VERSION}"
  else
    echo "install_gltf_tools.sh: bpy ${BPY_VERSION} has wheels for CPython 3.11 only; the Blender tests skip" >&2
  fi
fi
