"""The user's asset back through the shipped re-texture workflow in the real engine: a skinned, animated glTF (two
joints, an animation, a morph target, its own UVs and texture) comes back with the painted texture and everything
else as it was, valid for the Khronos validator and imported by Blender with its rig."""

from __future__ import annotations

import json
from pathlib import Path

import gltf_clients
import pytest

from comfyui_genesistex.gtex_core import gltf_document as gdoc
from comfyui_genesistex.headless.testing import skinned_asset
from comfyui_genesistex.headless.workflows import overrides, shipped

WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"


@pytest.fixture(scope="module")
def character(plugin_host):
    d = plugin_host.input_dir / "3d"
    d.mkdir(exist_ok=True)
    path = d / "gtex_test_character.glb"
    path.write_bytes(skinned_asset.skinned_glb())
    yield path
    path.unlink()


def test_retexture_workflow_gives_back_the_rigged_file(plugin_host, character):
    name = "genesistex_retexture_region"
    api = json.loads((WORKFLOWS / "api" / f"{name}.api.json").read_text())
    prompt = overrides.swap_loaders(api, shipped.VARIANTS[name].arch)
    prompt = overrides.apply_overrides(prompt, overrides.Overrides(
        mesh=f"3d/{character.name}", view_size=128, steps=1, texture_size=256))
    result = plugin_host.run_prompt(prompt)
    export_id = next(k for k, v in prompt.items() if v["class_type"] == "GTexExportGLB")
    glb = plugin_host.output_dir / result.output(export_id)
    before, before_bin = gdoc.parse_glb(character.read_bytes())
    after, _ = gdoc.parse_glb(glb.read_bytes())
    for key in ("nodes", "skins", "animations", "meshes", "accessors", "cameras", "extensions", "scenes", "extras"):
        assert after[key] == before[key], key
    assert after["materials"][0]["name"] == skinned_asset.MATERIAL
    gltf_clients.assert_valid(glb)
    seen = gltf_clients.blender_import(glb)
    assert seen["armatures"] == {"Armature": ["Bone_Root", "Bone_Tip"]}
    assert seen["actions"] == [skinned_asset.ANIMATION]
    [body] = [m for m in seen["meshes"].values() if m["armature_modifier"]]
    assert body["shape_keys"] == ["Basis", skinned_asset.MORPH_TARGET] and body["smooth_share"] > 0.8
    assert body["materials"][skinned_asset.MATERIAL][1] == [256, 256]  # the painted texture on Base Color
