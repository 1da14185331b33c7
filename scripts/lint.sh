#!/usr/bin/env bash
# Lint and type-check (configured in pyproject.toml): ruff over the repository, mypy over gtex_core, and the
# Comfy Registry's own checks (metadata fields, its ruff rules over the published files).
# test.sh runs this before the tests; run it alone inside the venv: bash scripts/lint.sh
set -euo pipefail
cd "$(dirname "$0")/.."
python -m ruff check .
python -m mypy
python scripts/check_registry.py
