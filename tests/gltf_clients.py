"""The clients users open our GLBs in, for tests: the Khronos glTF Validator (npm ``gltf-validator``, installed by
``scripts/install_gltf_tools.sh`` under ``.host/gltf-validator``) and Blender as a Python module (PyPI ``bpy``, in a
virtual environment of its own under ``.host/bpy``: its wheel pins its own numpy). Neither is needed at run time.

Tests that need one skip when it is missing, unless ``GTEX_REQUIRE_GLTF_TOOLS`` is set (``scripts/test.sh`` sets
it after installing them)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VALIDATOR_MODULES = REPO / ".host" / "gltf-validator" / "node_modules"
VALIDATOR_SCRIPT = REPO / "tests" / "tools" / "validate_gltf.js"
BLENDER_PYTHON = REPO / ".host" / "bpy" / "bin" / "python"
BLENDER_SCRIPT = REPO / "tests" / "tools" / "blender_import.py"
REQUIRE_ENV = "GTEX_REQUIRE_GLTF_TOOLS"


def _required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def validator_available() -> bool:
    return shutil.which("node") is not None and (VALIDATOR_MODULES / "gltf-validator").is_dir()


def blender_available() -> bool:
    return BLENDER_PYTHON.is_file()


def _missing(what: str) -> None:
    text = f"{what} is not installed (bash scripts/install_gltf_tools.sh)"
    if _required():
        pytest.fail(text)
    pytest.skip(text)


def validate(*paths) -> list[dict]:
    """The validator's report of each file: {"file", "errors", "warnings", "infos", "hints", "messages"}."""
    if not validator_available():
        _missing("the Khronos glTF Validator")
    proc = subprocess.run(["node", str(VALIDATOR_SCRIPT), str(VALIDATOR_MODULES), *map(str, paths)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return [json.loads(line) for line in proc.stdout.splitlines() if line.strip()]


def assert_valid(*paths) -> None:
    """Every file: 0 errors and 0 warnings from the validator."""
    bad = [r for r in validate(*paths) if r["errors"] or r["warnings"]]
    assert not bad, "glTF Validator: " + "; ".join(
        f"{r['file']}: {r['errors']} errors, {r['warnings']} warnings: {r['messages']}" for r in bad)


def blender_import(path) -> dict:
    """What Blender's glTF importer makes of ``path`` (``tests/tools/blender_import.py``): objects, armatures,
    actions, shape keys, smooth-shaded share, the image wired to Base Color."""
    if not blender_available():
        _missing("Blender (bpy)")
    proc = subprocess.run([str(BLENDER_PYTHON), str(BLENDER_SCRIPT), str(path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])
