"""The user's asset back through the shipped re-texture workflow in the real engine: a skinned, animated glTF (two
joints, an animation, a morph target, its own UVs and texture) comes back with the painted texture and everything
else as it was, valid for the Khronos validator and imported by Blender with its rig."""

from __future__ import annotations

import json
from pathlib import Path

import gltf_clients
import pytest

from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.headless.testing import skinned_asset
from comfyui_genesistex.headless.workflows import overrides, shipped

WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"


def _in_input(plugin_host, name: str, data: bytes):
    """``data`` as input/3d/``name`` for the module's tests, removed afterwards."""
    path = plugin_host.input_dir / "3d" / name
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(data)
    yield path
    path.unlink()


@pytest.fixture(scope="module")
def character(plugin_host):
    yield from _in_input(plugin_host, "gtex_test_character.glb", skinned_asset.skinned_glb())


@pytest.fixture(scope="module")
def visored(plugin_host):
    """The character with a part without UVs (a see-through "Visor" in a factor-only material)."""
    yield from _in_input(plugin_host, "gtex_test_visored.glb", skinned_asset.skinned_glb(visor=True))


def _run_on_character(plugin_host, character, name: str, uv_mode: str | None = None) -> Path:
    """The shipped workflow ``name`` (tiny models, small views, 1 step) on the character; its GLB's path."""
    api = json.loads((WORKFLOWS / "api" / f"{name}.api.json").read_text())
    prompt = overrides.swap_loaders(api, shipped.VARIANTS[name].arch)
    prompt = overrides.apply_overrides(prompt, overrides.Overrides(
        mesh=f"3d/{character.name}", view_size=128, steps=1, texture_size=256))
    if uv_mode is not None:
        [unwrap] = [v for v in prompt.values() if v["class_type"] == "GTexUVUnwrap"]
        unwrap["inputs"]["mode"] = uv_mode
    result = plugin_host.run_prompt(prompt)
    export_id = next(k for k, v in prompt.items() if v["class_type"] == "GTexExportGLB")
    return plugin_host.output_dir / result.output(export_id)


def _assert_valid_and_rigged_in_blender(glb: Path) -> dict:
    """0 errors and 0 warnings from the validator; Blender finds the armature, the action, the shape key, smooth
    shading and the painted 256² texture on Base Color. Returns what Blender found."""
    gltf_clients.assert_valid(glb)
    seen = gltf_clients.blender_import(glb)
    assert seen["armatures"] == {"Armature": ["Bone_Root", "Bone_Tip"]}
    assert seen["actions"] == [skinned_asset.ANIMATION]
    [body] = [m for m in seen["meshes"].values() if m["armature_modifier"]]
    assert body["shape_keys"] == ["Basis", skinned_asset.MORPH_TARGET] and body["smooth_share"] > 0.8
    assert body["materials"][skinned_asset.MATERIAL][1] == [256, 256]
    return seen


def test_retexture_workflow_gives_back_the_rigged_file(plugin_host, character):
    glb = _run_on_character(plugin_host, character, "genesistex_retexture_region")
    before, _ = gdoc.parse_glb(character.read_bytes())
    after, _ = gdoc.parse_glb(glb.read_bytes())
    for key in ("nodes", "skins", "animations", "meshes", "accessors", "cameras", "extensions", "scenes", "extras"):
        assert after[key] == before[key], key
    assert after["materials"][0]["name"] == skinned_asset.MATERIAL
    _assert_valid_and_rigged_in_blender(glb)


def test_an_unwrap_in_the_graph_keeps_the_rig(plugin_host, character):
    """The fast preview with UV Unwrap set to xatlas: the character is painted in a new layout and still comes back
    rigged (its body re-indexed to the unwrap; nodes, skin, animation and morph target as they were)."""
    glb = _run_on_character(plugin_host, character, "genesistex_fast_preview", uv_mode="xatlas")
    before, _ = gdoc.parse_glb(character.read_bytes())
    after, _ = gdoc.parse_glb(glb.read_bytes())
    for key in ("nodes", "skins", "animations", "cameras", "extensions", "scenes", "extras"):
        assert after[key] == before[key], key
    [prim] = after["meshes"][0]["primitives"]
    assert {"JOINTS_0", "WEIGHTS_0", "NORMAL", "TEXCOORD_1"} <= set(prim["attributes"]) and len(prim["targets"]) == 1
    _assert_valid_and_rigged_in_blender(glb)


def test_a_file_with_partial_uvs_keeps_its_layout(plugin_host, visored):
    """The re-texture workflow on a file whose visor has no UVs: UV Unwrap (keep_if_valid) keeps the body's own UVs
    and charts the visor into the layout's free space; the body comes back byte for byte, the visor re-indexed
    with UVs, its glass material showing the painted texture with its alpha."""
    glb = _run_on_character(plugin_host, visored, "genesistex_retexture_region")
    before, _ = gdoc.parse_glb(visored.read_bytes())
    after, _ = gdoc.parse_glb(glb.read_bytes())
    for key in ("nodes", "skins", "animations", "cameras", "extensions", "scenes", "extras"):
        assert after[key] == before[key], key
    assert after["meshes"][0] == before["meshes"][0]  # the body: its own UVs and accessors
    [visor] = after["meshes"][1]["primitives"]
    assert set(visor["attributes"]) == {"POSITION", "NORMAL", "TEXCOORD_0"}
    glass = after["materials"][1]
    assert glass["name"] == skinned_asset.GLASS and glass["pbrMetallicRoughness"]["baseColorFactor"][3] == 0.5
    assert "baseColorTexture" in glass["pbrMetallicRoughness"]
    seen = _assert_valid_and_rigged_in_blender(glb)
    assert seen["meshes"][skinned_asset.VISOR]["materials"][skinned_asset.GLASS][1] == [256, 256]


@pytest.fixture(scope="module")
def headed(plugin_host):
    """The character with one texture per material: its body ("Skin", 64²) and its head ("Face", 96x64)."""
    yield from _in_input(plugin_host, "gtex_test_headed.glb", skinned_asset.skinned_glb(head=True))


@pytest.mark.parametrize("name", ["genesistex_retexture_region", "genesistex_fast_preview"])
def test_one_texture_per_material_comes_back_per_material(plugin_host, headed, name):
    """Both materials keep their own UVs and get their painted image back at their own sizes, written into the
    images they had (no image added); the rig as it was."""
    glb = _run_on_character(plugin_host, headed, name)
    before, _ = gdoc.parse_glb(headed.read_bytes())
    after, _ = gdoc.parse_glb(glb.read_bytes())
    for key in ("nodes", "skins", "animations", "meshes", "accessors", "cameras", "extensions", "scenes", "extras"):
        assert after[key] == before[key], key
    assert len(after["images"]) == len(before["images"]) == 2
    gltf_clients.assert_valid(glb)
    seen = gltf_clients.blender_import(glb)
    gltf_clients.assert_blender_finds_the_test_character(seen, 64)
    assert seen["meshes"][skinned_asset.HEAD]["materials"][skinned_asset.FACE][1] == list(
        skinned_asset.FACE_IMAGE_SIZE)
