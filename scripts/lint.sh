#!/usr/bin/env bash
# Lint and type-check (configured in pyproject.toml): ruff over the repository, mypy over gtex_core.
# test.sh runs this before the tests; run it alone inside the venv: bash scripts/lint.sh
set -euo pipefail
cd "$(dirname "$0")/.."
python -m ruff check .
python -m mypy
