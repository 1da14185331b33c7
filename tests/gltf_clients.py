"""The clients users open our GLBs in, for tests: the Khronos glTF Validator (npm ``gltf-validator``, installed by
``scripts/install_gltf_tools.sh`` under ``.host/gltf-validator``), gltf-transform (npm ``@gltf-transform/cli``,
``.host/gltf-transform``: it compresses and quantizes files as users' pipelines do) and Blender as a Python module
(PyPI ``bpy``, in a virtual environment of its own under ``.host/bpy``: its wheel pins its own numpy). None is
needed at run time.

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
GLTF_TRANSFORM = REPO / ".host" / "gltf-transform" / "node_modules" / ".bin" / "gltf-transform"
BLENDER_PYTHON = REPO / ".host" / "bpy" / "bin" / "python"
BLENDER_SCRIPT = REPO / "tests" / "tools" / "blender_import.py"
BLENDER_TANGENTS = REPO / "tests" / "tools" / "blender_tangents.py"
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


def gltf_transform(command: str, source, target, *options: str):
    """``gltf-transform COMMAND SOURCE TARGET [OPTIONS]`` (e.g. ``draco``, ``quantize``, ``meshopt``); returns
    ``target``."""
    if shutil.which("node") is None or not GLTF_TRANSFORM.is_file():
        _missing("gltf-transform")
    proc = subprocess.run([str(GLTF_TRANSFORM), command, str(source), str(target), *options], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return target


def blender_import(path) -> dict:
    """What Blender's glTF importer makes of ``path`` (``tests/tools/blender_import.py``): objects, armatures,
    actions, shape keys, smooth-shaded share, the image wired to Base Color."""
    if not blender_available():
        _missing("Blender (bpy)")
    proc = subprocess.run([str(BLENDER_PYTHON), str(BLENDER_SCRIPT), str(path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def blender_tangent_agreement(path) -> dict:
    """How a GLB's TANGENT frame compares with the MikkTSpace frame Blender computes for it
    (``tests/tools/blender_tangents.py``): loops, mean_deg, p99_deg, handedness."""
    if not blender_available():
        _missing("Blender (bpy)")
    proc = subprocess.run([str(BLENDER_PYTHON), str(BLENDER_TANGENTS), str(path)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def assert_blender_finds_the_test_character(seen: dict, image_size: int) -> None:
    """Blender's import (:func:`blender_import`) of the test character (``headless/testing/skinned_asset.py``):
    its armature, action, shape key and vertex groups, smooth shading, and the painted image (``image_size``
    square) feeding Base Color."""
    assert seen["armatures"] == {"Armature": ["Bone_Root", "Bone_Tip"]}
    from comfyui_genesistex.headless.testing import skinned_asset

    assert seen["actions"] == [skinned_asset.ANIMATION]
    [body] = [m for m in seen["meshes"].values() if m["armature_modifier"]]
    assert body["shape_keys"] == ["Basis", skinned_asset.MORPH_TARGET]
    assert body["vertex_groups"] == ["Bone_Root", "Bone_Tip"]
    assert body["smooth_share"] > 0.8  # the side is smooth; the caps are flat in the file too
    assert body["materials"][skinned_asset.MATERIAL][1] == [image_size, image_size]
