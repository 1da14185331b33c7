"""Files as users have them: what a glTF asks of its reader is checked before trimesh reads it, every failure to
read one is a GTexError naming the file, and what parses is written back as valid JSON with the same values."""

from __future__ import annotations

import copy
import json
import struct

import gltf_clients
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core.errors import GTexError
from comfyui_genesistex.gtex_core.gltf import json_text
from comfyui_genesistex.headless.testing import skinned_asset


@pytest.fixture(scope="module")
def character():
    return gdoc.parse_glb(skinned_asset.skinned_glb())


def _glb_text(text: str, binary: bytes) -> bytes:
    """A GLB of JSON text as given (for what json.dumps would not write) and a binary chunk."""
    t = text.encode("utf-8")
    t += b" " * (-len(t) % 4)
    b = binary + b"\0" * (-len(binary) % 4)
    chunks = struct.pack("<II", len(t), 0x4E4F534A) + t + struct.pack("<II", len(b), 0x004E4942) + b
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _variant(tmp_path, character, name: str, change) -> str:
    doc, binary = character
    doc = copy.deepcopy(doc)
    change(doc)
    path = tmp_path / f"{name}.glb"
    path.write_bytes(gdoc.glb_from(doc, binary))
    return str(path)


def _requires(*extensions):
    def change(doc):
        doc["extensionsUsed"] = list(extensions)
        doc["extensionsRequired"] = list(extensions)
    return change


def _mode(mode):
    def change(doc):
        doc["meshes"][0]["primitives"][0]["mode"] = mode
    return change


class TestRequiredExtensions:
    @pytest.mark.parametrize("extension, hint", [
        ("KHR_texture_basisu", "PNG or JPEG"),
        ("VENDOR_unknown_thing", "without it"),
    ])
    def test_an_extension_not_read_is_named_before_reading(self, tmp_path, character, extension, hint):
        path = _variant(tmp_path, character, "needs", _requires(extension))
        expected = f"needs.glb requires the glTF extension {extension}.*{hint}"
        with pytest.raises(gdoc.GltfUnreadableError, match=expected):
            gloading.load_mesh(path)

    def test_every_unread_one_is_listed(self, tmp_path, character):
        path = _variant(tmp_path, character, "two", _requires("KHR_texture_basisu", "VENDOR_x"))
        with pytest.raises(gdoc.GltfUnreadableError, match=r"KHR_texture_basisu \(and VENDOR_x\)"):
            gloading.load_mesh(path)

    def test_extensions_that_change_no_geometry_load(self, tmp_path, character):
        path = _variant(tmp_path, character, "looks", _requires("KHR_materials_unlit", "KHR_texture_transform",
                                                               "KHR_lights_punctual"))
        assert gloading.load_mesh(path).faces.shape[0] > 0

    def test_an_extension_only_used_is_not_a_reason(self, character):
        doc = {"extensionsUsed": ["KHR_draco_mesh_compression"], "meshes": []}
        assert gdoc.checks.unread_extensions(doc) == []
        gdoc.check_readable(doc, "x.glb")


class TestPrimitiveModes:
    @pytest.mark.parametrize("mode", [None, "4", 7, True, 4.5])
    def test_a_mode_that_is_not_glTFs_is_refused(self, tmp_path, character, mode):
        path = _variant(tmp_path, character, "mode", _mode(mode))
        with pytest.raises(gdoc.GltfUnreadableError, match=r"mode.*the integers 0-6"):
            gloading.load_mesh(path)


class TestLoadErrors:
    """No raw exception leaves load_mesh: every failure is a GTexError that names the file."""

    def test_json_nested_too_deep(self, tmp_path, character):
        doc, binary = character
        text = json.dumps(doc, separators=(",", ":"))
        path = tmp_path / "deep.glb"
        path.write_bytes(_glb_text(text[:-1] + ',"extras":' + '{"a":' * 5000 + "1" + "}" * 5000 + "}", binary))
        with pytest.raises(GTexError, match="deep.glb: the glTF JSON is nested too deeply"):
            gloading.load_mesh(str(path))

    def test_a_nan_literal_loads_and_the_export_says_it_rebuilds(self, tmp_path, character):
        """NaN is not JSON, but trimesh writes it in accessor bounds: the geometry loads, and the document is not
        written back (it would not be valid), which the notes say."""
        doc, binary = character
        text = json.dumps(doc, separators=(",", ":"))
        path = tmp_path / "nan.glb"
        path.write_bytes(_glb_text(text[:-1] + ',"extras":{"x":NaN}}', binary))
        mesh = gloading.load_mesh(str(path))
        assert not gexport.write_back_applies(mesh)
        assert any("rebuilds the file" in n and "'NaN' is not a JSON number" in n for n in mesh.notes)

    def test_an_image_uri_with_a_nul_is_named(self, tmp_path, character):
        def change(doc):
            image = doc["images"][0]
            image.pop("bufferView")
            image.pop("mimeType", None)
            image["uri"] = "skin%00.png"
        path = _variant(tmp_path, character, "nul", change)
        mesh = gloading.load_mesh(path)  # the geometry still loads; the document is not kept, and that is said
        assert any("NUL character" in n and "rebuilds the file" in n for n in mesh.notes)

    @pytest.mark.parametrize("case", ["index_past_the_vertices", "two_component_positions", "accessor_past_buffer"])
    def test_damaged_geometry_is_a_gtex_error_naming_the_file(self, tmp_path, character, case):
        def change(doc):
            prim = doc["meshes"][0]["primitives"][0]
            if case == "index_past_the_vertices":
                doc["accessors"][prim["indices"]]["count"] += 3  # the index data now runs into other data
                doc["accessors"][prim["attributes"]["POSITION"]]["count"] = 4
            elif case == "two_component_positions":
                doc["accessors"][prim["attributes"]["POSITION"]]["type"] = "VEC2"
            else:
                doc["accessors"][prim["attributes"]["POSITION"]]["byteOffset"] = 10**9
        path = _variant(tmp_path, character, case, change)
        with pytest.raises(GTexError, match=f"{case}.glb"):  # a raw ValueError from trimesh, before the guard
            gloading.load_mesh(path)


class TestJsonText:
    def test_numbers_beyond_a_double_are_kept_as_written(self):
        doc = json_text.loads(b'{"a":1e400,"b":-1E+999,"c":0.5,"d":12345678901234567890123}', "x")
        assert doc["a"] == json_text.RawNumber("1e400") and doc["c"] == 0.5
        text = json_text.dumps(doc)
        assert text == '{"a":1e400,"b":-1E+999,"c":0.5,"d":12345678901234567890123}'
        json.loads(text, parse_constant=lambda t: pytest.fail(t))  # no Infinity in what is written

    def test_lone_surrogates_are_escaped_and_round_trip(self):
        doc = json_text.loads('{"name":"bone\\ud800x","ok":"\\ud83d\\ude00 é"}', "x")
        text = json_text.dumps(doc)
        text.encode("utf-8")  # writable as UTF-8
        assert "\\ud800" in text and "😀 é" in text
        assert json.loads(text) == doc

    def test_a_string_that_looks_like_a_placeholder_is_left_alone(self):
        doc = {"s": "\x01gtex-raw-0000000000000000-0", "n": json_text.RawNumber("1e999")}
        assert json.loads(json_text.dumps(doc).replace("1e999", "0"))["s"] == doc["s"]

    def test_a_computed_nan_is_refused(self):
        with pytest.raises(ValueError):
            json_text.dumps({"x": float("nan")})


class TestWriteBackStaysValid:
    def test_huge_numbers_and_odd_names_come_back_valid_and_the_same(self, tmp_path, character):
        doc, binary = character
        doc = copy.deepcopy(doc)
        doc["nodes"][0]["name"] = "Body\ud800"
        text = json.dumps(doc, separators=(",", ":"))
        text = text[:-1] + ',"extras":{"limit":1e400,"tiny":-2e-400}}'
        path = tmp_path / "odd.glb"
        path.write_bytes(_glb_text(text, binary))
        mesh = gloading.load_mesh(str(path))
        assert gexport.write_back_applies(mesh)
        result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path / "out"), "odd")
        with open(result.paths[0], "rb") as fh:
            glb = fh.read()
        length = struct.unpack_from("<I", glb, 12)[0]
        written = glb[20:20 + length].decode("utf-8")
        assert '"limit":1e400' in written and "Infinity" not in written
        after, _ = gdoc.parse_glb(glb)
        assert after["nodes"][0]["name"] == "Body\ud800"
        gltf_clients.assert_valid(result.paths[0])
