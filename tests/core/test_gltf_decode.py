"""Compressed and quantized files as users' pipelines write them (gltf-transform ``draco``, ``quantize``,
``meshopt``; normalized integer UVs): decoded at load into the plain document, painted, and written back valid with
the rig kept."""

from __future__ import annotations

import copy
import struct

import gltf_clients
import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.gltf import accessors, decode, meshopt
from comfyui_genesistex.headless.testing import skinned_asset


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The test character and Khronos' Duck, plain and as gltf-transform compresses and quantizes them."""
    folder = tmp_path_factory.mktemp("encoded")
    (folder / "character.glb").write_bytes(skinned_asset.skinned_glb())
    (folder / "duck.glb").write_bytes(open(gltf_clients.REPO.parent / "shared" / "meshes" / "Duck.glb", "rb").read())
    out = {}
    for stem in ("character", "duck"):
        out[stem] = folder / f"{stem}.glb"
        for command in ("draco", "quantize", "meshopt"):
            out[f"{stem}-{command}"] = gltf_clients.gltf_transform(command, out[stem], folder / f"{stem}-{command}.glb")
    return out


def _required(path) -> list[str]:
    doc, _ = gdoc.parse_glb(open(path, "rb").read())
    return doc.get("extensionsRequired") or []


@pytest.mark.parametrize("stem", ["character", "duck"])
@pytest.mark.parametrize("command, extension", [("draco", decode.DRACO), ("quantize", decode.QUANTIZATION),
                                                ("meshopt", decode.MESHOPT)])
class TestEncodedFiles:
    def test_they_load_as_the_plain_file_does(self, files, stem, command, extension):
        assert extension in _required(files[f"{stem}-{command}"])  # the fixture is what the test is about
        plain = gloading.load_mesh(str(files[stem]))
        encoded = gloading.load_mesh(str(files[f"{stem}-{command}"]))
        assert encoded.faces.shape == plain.faces.shape
        assert encoded.uvs is not None and plain.uvs is not None
        assert 0 <= float(encoded.uvs.min()) and float(encoded.uvs.max()) <= 1  # not raw integers
        # the same surface in the same texture space (both encoders quantize: within their steps)
        lo, hi = plain.vertices.min(0).values, plain.vertices.max(0).values
        assert torch.allclose(encoded.vertices.min(0).values, lo, atol=2e-3 * float((hi - lo).max()))
        assert torch.allclose(encoded.vertices.max(0).values, hi, atol=2e-3 * float((hi - lo).max()))
        assert abs(float(encoded.uvs.mean()) - float(plain.uvs.mean())) < 2e-3
        assert any(n.startswith("decoded its") and "uncompressed" in n for n in encoded.notes)

    @pytest.mark.parametrize("uvs", ["kept", "unwrapped"])
    def test_they_come_back_valid_and_plain_with_the_rig(self, files, tmp_path, stem, command, extension, uvs):
        mesh = gloading.load_mesh(str(files[f"{stem}-{command}"]))
        if uvs == "unwrapped":
            mesh, _ = guv.ensure_uvs(mesh, "xatlas")
        assert gexport.write_back_applies(mesh)
        result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), stem)
        after, _ = gdoc.parse_glb(open(result.paths[0], "rb").read())
        assert extension not in (after.get("extensionsUsed") or []) + (after.get("extensionsRequired") or [])
        gltf_clients.assert_valid(result.paths[0])
        seen = gltf_clients.blender_import(result.paths[0])
        if stem == "character":
            gltf_clients.assert_blender_finds_the_test_character(seen, 32)
        else:
            [duck] = seen["meshes"].values()
            assert duck["smooth_share"] > 0.99 and list(duck["materials"].values())[0][1] == [32, 32]


def test_meshopt_animation_data_decodes_to_the_files_values(files):
    """The character's animation as gltf-transform's meshopt writes it (rotations through the quaternion filter,
    16-bit normalized): the decoded keys are the plain file's within the 16-bit step."""
    def rotations(path):
        source = gdoc.read_document(str(path))
        if decode.needs_decoding(source.document):
            source, _ = decode.decode(source)
        doc = source.document
        [channel] = [c for c in doc["animations"][0]["channels"] if c["target"]["path"] == "rotation"][:1]
        index = doc["animations"][0]["samplers"][channel["sampler"]]["output"]
        rows = accessors.accessor_rows(doc, source.binary, index).astype(np.float64)
        return rows / 32767 if doc["accessors"][index]["componentType"] == 5122 else rows

    plain, packed = rotations(files["character"]), rotations(files["character-meshopt"])
    assert packed.shape == plain.shape
    assert np.abs(np.abs((packed * plain).sum(1)) - 1).max() < 1e-3  # the same rotations (q and -q alike)


class TestMeshoptCodec:
    def test_the_specs_four_bit_example(self):
        """EXT_meshopt_compression, Appendix A: 10 bytes of one 4-bit sentinel group decode to its 16 deltas."""
        group = bytes([0x17, 0x5F, 0xF0, 0xBC, 0x77, 0xA9, 0x21, 0x00, 0x34, 0xB5])
        stride = 4  # byte 0 carries the example's group; the other three bytes are all-zero groups
        stream = bytes([0xA0]) + bytes([0b10]) + group + bytes([0]) * 3 + bytes(32)
        out = meshopt.decode_attributes(stream, 16, stride)
        deltas = [-1, -4, -3, 26, -91, 0, -6, 6, -4, -4, 5, -5, 1, -1, 0, 0]
        assert out[:, 0].tolist() == (np.cumsum(deltas) % 256).tolist() and not out[:, 1:].any()

    def test_left_over_bytes_are_an_error(self):
        stream = bytes([0xA0]) + bytes(4) + bytes(5) + bytes(32)
        with pytest.raises(meshopt.MeshoptError, match="left over"):
            meshopt.decode_attributes(stream, 16, 4)

    def test_a_short_stream_is_an_error_not_an_index_error(self):
        with pytest.raises(meshopt.MeshoptError):
            meshopt.decode_view(bytes([0xE1, 0x00]), 3, 2, "TRIANGLES")
        with pytest.raises(meshopt.MeshoptError, match="unknown meshopt mode"):
            meshopt.decode_view(bytes(40), 3, 4, "STRIPS")

    def test_index_sequences(self):
        # deltas +5 (baseline 0), +7 (baseline 1), -2 (baseline 0): 5, 7, 3
        def code(delta, base):
            z = (delta << 1) if delta >= 0 else ((~delta) << 1) | 1
            return (z << 1) | base
        stream = bytes([0xD1, code(5, 0), code(7, 1), code(-2, 0)]) + bytes(4)
        assert meshopt.decode_indices(stream, 3).tolist() == [5, 7, 3]


def test_without_dracopy_the_message_says_how_to_get_it(files, monkeypatch):
    monkeypatch.setattr(decode, "draco_available", lambda: False)
    with pytest.raises(gdoc.GltfUnreadableError, match=r"KHR_draco_mesh_compression.*pip install DracoPy"):
        gloading.load_mesh(str(files["character-draco"]))


class TestNormalizedTexcoords:
    """Core glTF lets UVs be normalized unsigned integers (no extension): they are read as the values they stand
    for, and the file's layout is kept."""

    @pytest.fixture
    def file(self, tmp_path):
        doc, binary = gdoc.parse_glb(skinned_asset.skinned_glb())
        uv_index = doc["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]
        uvs = accessors.accessor_rows(doc, binary, uv_index)
        buf = accessors.AccessorBuffer(doc, binary)
        buf.refill(uv_index, np.round(uvs * 65535).astype(np.uint16), 5123)
        doc["accessors"][uv_index]["normalized"] = True
        doc["buffers"] = [{"byteLength": len(buf.data)}]
        path = tmp_path / "normalized.glb"
        path.write_bytes(gdoc.glb_from(doc, bytes(buf.data)))
        (tmp_path / "plain.glb").write_bytes(skinned_asset.skinned_glb())
        return path, uvs

    def test_the_uvs_are_the_values_they_stand_for(self, file):
        path, _ = file
        mesh = gloading.load_mesh(str(path))
        plain = gloading.load_mesh(str(path.parent / "plain.glb"))
        assert mesh.uvs is not None and plain.uvs is not None and mesh.uvs.shape == plain.uvs.shape
        assert float((mesh.uvs - plain.uvs).abs().max()) <= 1 / 65535
        assert guv.ensure_uvs(mesh, "keep")[0].uvs is mesh.uvs  # kept: the file's layout is valid

    def test_decode_changes_a_copy_only(self, file):
        path, _ = file
        source = gdoc.read_document(str(path))
        before = copy.deepcopy(source.document)
        plain, decoded = decode.decode(source)
        assert source.document == before and decoded.dequantized == 1 and decoded.draco_primitives == 0
        index = plain.document["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"]
        acc = plain.document["accessors"][index]
        assert acc["componentType"] == accessors.FLOAT and "normalized" not in acc


class TestSparseAccessors:
    def _doc(self, with_base: bool):
        base = np.arange(12, dtype=np.float32).reshape(4, 3)
        at = np.array([1, 3], np.uint16)
        values = np.array([[10, 10, 10], [20, 20, 20]], np.float32)
        binary = base.tobytes() + at.tobytes() + values.tobytes()
        views = [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                 {"buffer": 0, "byteOffset": 48, "byteLength": 4},
                 {"buffer": 0, "byteOffset": 52, "byteLength": 24}]
        acc = {"componentType": 5126, "type": "VEC3", "count": 4,
               "sparse": {"count": 2, "indices": {"bufferView": 1, "componentType": 5123},
                          "values": {"bufferView": 2}}}
        if with_base:
            acc["bufferView"] = 0
        return {"accessors": [acc], "bufferViews": views}, binary, base, values

    @pytest.mark.parametrize("with_base", [True, False])
    def test_sparse_values_replace_the_base_or_zeros(self, with_base):
        doc, binary, base, values = self._doc(with_base)
        rows = accessors.accessor_rows(doc, binary, 0)
        expected = base.copy() if with_base else np.zeros_like(base)
        expected[[1, 3]] = values
        assert np.array_equal(rows, expected)

    def test_a_sparse_index_past_the_count_is_refused(self):
        doc, binary, _, _ = self._doc(True)
        binary = binary[:48] + struct.pack("<HH", 1, 9) + binary[52:]
        with pytest.raises(accessors.AccessorError, match="sparse index past its 4"):
            accessors.accessor_rows(doc, binary, 0)

    def test_data_past_its_view_is_refused(self):
        doc, binary, _, _ = self._doc(True)
        doc["accessors"][0]["count"] = 5
        with pytest.raises(accessors.AccessorError, match="do not fit their bufferView"):
            accessors.accessor_rows(doc, binary, 0)


@pytest.mark.parametrize("uvs", ["kept", "unwrapped"])
def test_a_sparse_morph_target_keeps_the_rig(tmp_path, uvs):
    """Exporters write shape keys as sparse accessors without a bufferView (zeros but for the moved vertices):
    read as glTF defines them, the file comes back with its rig on both paths."""
    doc, binary = gdoc.parse_glb(skinned_asset.skinned_glb())
    prim = doc["meshes"][0]["primitives"][0]
    index = prim["targets"][0]["POSITION"]
    deltas = accessors.accessor_rows(doc, binary, index).copy()
    size = np.abs(deltas).sum(1)
    moved = np.flatnonzero(size > np.median(size)).astype(np.uint16)  # the shape key moves these; the rest stay
    assert 0 < len(moved) < len(deltas)
    deltas[size <= np.median(size)] = 0
    buf = accessors.AccessorBuffer(doc, binary)
    at = buf.add(moved[:, None], 5123, "SCALAR", accessors.ELEMENT_ARRAY_BUFFER)
    values = buf.add(deltas[moved], 5126, "VEC3", accessors.ARRAY_BUFFER)
    acc = doc["accessors"][index]
    acc.pop("bufferView")
    acc.pop("byteOffset", None)
    acc["sparse"] = {"count": len(moved), "indices": {"bufferView": doc["accessors"][at]["bufferView"],
                                                      "componentType": 5123},
                     "values": {"bufferView": doc["accessors"][values]["bufferView"]}}
    doc["accessors"] = doc["accessors"][:-2]  # the helper accessors: only their views are used
    for view in doc["bufferViews"][-2:]:
        view.pop("target", None)  # sparse data is not a vertex or index buffer
    doc["buffers"] = [{"byteLength": len(buf.data)}]
    path = tmp_path / "sparse.glb"
    path.write_bytes(gdoc.glb_from(doc, bytes(buf.data)))
    assert np.array_equal(accessors.accessor_rows(*gdoc.parse_glb(path.read_bytes()), index), deltas)
    mesh = gloading.load_mesh(str(path))
    if uvs == "unwrapped":
        mesh, _ = guv.ensure_uvs(mesh, "xatlas")
    assert gexport.write_back_applies(mesh)
    result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path / "out"), "sparse")
    gltf_clients.assert_valid(result.paths[0])
    gltf_clients.assert_blender_finds_the_test_character(gltf_clients.blender_import(result.paths[0]), 32)


class TestStripsAndFans:
    def test_the_triangles_of_a_strip_and_a_fan(self):
        order = np.array([0, 1, 2, 3, 4])
        assert decode.triangle_list(order, 5).tolist() == [[0, 1, 2], [2, 1, 3], [2, 3, 4]]  # one winding
        assert decode.triangle_list(order, 6).tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4]]
        stitched = np.array([0, 1, 2, 2, 5, 5, 6, 7])  # two strips joined by degenerate triangles
        assert decode.triangle_list(stitched, 5).tolist() == [[0, 1, 2], [6, 5, 7]]

    @pytest.fixture
    def ribbon(self, tmp_path):
        """The test character with a ribbon beside it, a triangle strip of 20 vertices (no indices) and a fan."""
        doc, binary = gdoc.parse_glb(skinned_asset.skinned_glb())
        buf = accessors.AccessorBuffer(doc, binary)
        x = np.repeat(np.linspace(0, 1, 10), 2)
        y = np.tile([0.0, 0.2], 10)
        strip = np.stack([x, y, np.zeros(20)], 1).astype(np.float32)
        uv = np.stack([x, y * 5], 1).astype(np.float32)
        angle = np.linspace(0, np.pi, 9)
        fan = np.concatenate([[[0, -1, 0]], np.stack([np.cos(angle), -1 + np.sin(angle), np.zeros(9)], 1)])
        fan_uv = (fan[:, :2] + [1, 1]) / 2
        prims = []
        for mode, pos, tex, indices in ((5, strip, uv, None), (6, fan.astype(np.float32), fan_uv, np.arange(10))):
            prim = {"attributes": {"POSITION": buf.add(pos, 5126, "VEC3", accessors.ARRAY_BUFFER, bounds=True),
                                   "TEXCOORD_0": buf.add(tex, 5126, "VEC2", accessors.ARRAY_BUFFER)},
                    "mode": mode, "material": 0}
            if indices is not None:
                prim["indices"] = buf.add(indices[:, None], 5123, "SCALAR", accessors.ELEMENT_ARRAY_BUFFER)
            prims.append(prim)
        doc["meshes"].append({"name": "Ribbon", "primitives": prims})
        doc["nodes"].append({"name": "Ribbon", "mesh": len(doc["meshes"]) - 1, "translation": [2, 0, 0]})
        doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
        doc["buffers"] = [{"byteLength": len(buf.data)}]
        path = tmp_path / "ribbon.glb"
        path.write_bytes(gdoc.glb_from(doc, bytes(buf.data)))
        return path

    def test_they_load_as_their_triangles(self, ribbon):
        mesh = gloading.load_mesh(str(ribbon))
        body = gloading.load_mesh(str(_plain_character(ribbon.parent)))
        assert mesh.faces.shape[0] == body.faces.shape[0] + 18 + 8  # the strip's 18 triangles, the fan's 8
        assert any("triangle strips or fans (2 primitive(s)" in n for n in mesh.notes)

    @pytest.mark.parametrize("uvs", ["kept", "unwrapped"])
    def test_the_rig_stays_on_both_paths(self, ribbon, tmp_path, uvs):
        mesh = gloading.load_mesh(str(ribbon))
        mesh, _ = guv.ensure_uvs(mesh, "xatlas" if uvs == "unwrapped" else "keep")
        assert gexport.write_back_applies(mesh)
        result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path / "out"), "ribbon")
        gltf_clients.assert_valid(result.paths[0])
        seen = gltf_clients.blender_import(result.paths[0])
        gltf_clients.assert_blender_finds_the_test_character(seen, 32)
        assert "Ribbon" in seen["objects"]


def _plain_character(folder):
    path = folder / "plain.glb"
    path.write_bytes(skinned_asset.skinned_glb())
    return path
