"""The user's asset back: normals on every export, and the painted texture written back into the user's own glTF
(skins, animations, morph targets, names, cameras, lights, extras kept byte for byte)."""

from __future__ import annotations

import base64
import copy
import io
import json

import gltf_clients
import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.headless.testing import scene_files, skinned_asset


def _accessor_bytes(doc: dict, binary: bytes, index: int) -> bytes:
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    size = {5126: 4, 5125: 4, 5123: 2, 5121: 1}[acc["componentType"]] * {
        "SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return binary[start:start + size * acc["count"]]


def _image(doc: dict, binary: bytes, index: int):
    from PIL import Image

    view = doc["bufferViews"][doc["images"][index]["bufferView"]]
    start = view.get("byteOffset", 0)
    return Image.open(io.BytesIO(binary[start:start + view["byteLength"]]))


def _exported_normals(glb: bytes) -> list[tuple[np.ndarray, np.ndarray]]:
    """(positions, normals) of every primitive of GLB bytes."""
    doc, binary = gdoc.parse_glb(glb)
    out = []
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            attrs = prim["attributes"]
            assert "NORMAL" in attrs, attrs
            pos = np.frombuffer(_accessor_bytes(doc, binary, attrs["POSITION"]), np.float32).reshape(-1, 3)
            nrm = np.frombuffer(_accessor_bytes(doc, binary, attrs["NORMAL"]), np.float32).reshape(-1, 3)
            out.append((pos, nrm))
    return out


@pytest.fixture
def skinned(tmp_path):
    path = tmp_path / "character.glb"
    path.write_bytes(skinned_asset.skinned_glb())
    return path


class TestNormals:
    def test_unwrapped_smooth_mesh_gets_one_normal_per_position(self, mesh_path, tmp_path):
        """spot has no normals of its own: smooth ones, equal on both sides of every seam xatlas cut."""
        mesh = guv.xatlas_unwrap(gloading.load_mesh(mesh_path("spot.obj")), guv.UnwrapOptions(texture_size=256))
        glb = gexport.glb_bytes(mesh, torch.rand(32, 32, 3))
        [(pos, nrm)] = _exported_normals(glb)
        assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
        _, group = np.unique(pos, axis=0, return_inverse=True)
        group = group.reshape(-1)
        assert len(pos) > group.max() + 1  # the unwrap did split vertices at seams
        for g in np.flatnonzero(np.bincount(group) > 1)[:200]:
            same = nrm[group == g]
            assert np.abs(same - same[0]).max() < 1e-6
        # and they face outwards: along the face normals of the surface around them
        faces = mesh.faces.numpy()
        v = mesh.original_vertices().numpy()
        face_n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
        agree = (face_n * nrm[faces[:, 0]]).sum(axis=1) > 0
        assert agree.mean() > 0.95

    def test_file_normals_follow_the_unwrap(self, mesh_path):
        """Duck.glb has normals: after xatlas re-indexes the vertices each keeps its own (turned back into the
        node's frame by the export)."""
        duck = gloading.load_mesh(mesh_path("Duck.glb"))
        assert duck.normals is not None and bool(torch.isfinite(duck.normals).all())
        laid = guv.xatlas_unwrap(duck.replace(source_document=None), guv.UnwrapOptions(texture_size=256))
        assert laid.normals is not None and laid.normals.shape == (laid.num_vertices, 3)
        # every unwrapped vertex's normal is the one of the source vertex at its position
        # (positions repeat where the file has a hard edge: the normal must be one of that position's normals)
        src: dict = {}
        for p, n in zip(duck.vertices.numpy(), duck.normals.numpy()):
            src.setdefault(tuple(np.round(p, 5)), []).append(n)
        hits = [max(np.dot(m, n) for m in src[tuple(np.round(p, 5))])
                for p, n in zip(laid.vertices.numpy(), laid.normals.numpy()) if tuple(np.round(p, 5)) in src]
        assert len(hits) > 0.9 * laid.num_vertices and min(hits) > 0.999
        assert torch.equal(laid.export_normals, laid.normals)

    def test_hard_edges_of_the_file_are_kept(self, mesh_path):
        """BoxTextured.glb's cube has a normal per face corner: the export keeps them (not smoothed)."""
        box = gloading.load_mesh(mesh_path("BoxTextured.glb")).replace(source_document=None)
        [(pos, nrm)] = _exported_normals(gexport.glb_bytes(box, torch.rand(16, 16, 3)))
        axis_aligned = np.isclose(np.abs(nrm).max(axis=1), 1.0, atol=1e-5)
        assert axis_aligned.all()  # a smoothed cube corner would point along (1, 1, 1) / sqrt(3)

    def test_scene_normals_are_in_each_node_frame(self, tmp_path):
        """The truck scene: a scaled, turned root; each node's normals are its geometry's, turned into its frame
        (unit length, facing out)."""
        path = tmp_path / "truck.glb"
        scene_files.truck_glb(path)
        mesh = guv.xatlas_unwrap(gloading.load_mesh(str(path)), guv.UnwrapOptions(texture_size=256))
        for pos, nrm in _exported_normals(gexport.glb_bytes(mesh, torch.rand(32, 32, 3))):
            assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-4)
            outward = ((pos - pos.mean(axis=0)) * nrm).sum(axis=1) > 0
            assert outward.mean() > 0.8

    def test_obj_has_vn_for_every_vertex(self, mesh_path):
        mesh = guv.xatlas_unwrap(gloading.load_mesh(mesh_path("spot.obj")), guv.UnwrapOptions(texture_size=256))
        text = gexport.obj_payloads(mesh, torch.rand(8, 8, 3), "spot")["obj"].decode()
        vn = [line for line in text.splitlines() if line.startswith("vn ")]
        faces = [line for line in text.splitlines() if line.startswith("f ")]
        assert len(vn) == mesh.num_vertices and len(faces) == mesh.num_faces
        a = faces[0].split()[1].split("/")
        assert len(a) == 3 and a[0] == a[1] == a[2]
        import trimesh

        back = trimesh.load(io.BytesIO(text.encode()), file_type="obj", process=False)
        assert "vertex_normals" in back._cache.cache

    def test_bad_normals_are_ignored_with_a_note(self):
        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float64)
        f = np.array([[0, 1, 2]])
        m = gmesh.mesh_from_arrays(v, f, normals=np.zeros((2, 3)))
        assert m.normals is None and any("ignored the file's normals" in n for n in m.notes)
        m = gmesh.mesh_from_arrays(v, f, normals=[[0, 0, 2.0], [0, 0, 0], [np.nan, 0, 1]])
        assert torch.allclose(m.normals[0], torch.tensor([0.0, 0.0, 1.0]))
        assert bool(torch.isnan(m.normals[1:]).all())
        assert torch.allclose(m.export_normals, torch.tensor([0.0, 0.0, 1.0]).expand(3, 3))


class TestWriteBack:
    def test_only_the_base_colour_changes(self, skinned, tmp_path):
        source = gdoc.read_document(str(skinned), torch.zeros(1, 2))
        before, before_bin = gdoc.parse_glb(skinned.read_bytes())
        mesh = gloading.load_mesh(str(skinned))
        assert gexport.write_back_applies(mesh)
        texture = torch.rand(48, 48, 3)
        result = gexport.export_mesh(mesh, texture, str(tmp_path / "out"), "char", metadata={"prompt": "{}"})
        glb = open(result.paths[0], "rb").read()
        after, after_bin = gdoc.parse_glb(glb)
        changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
        assert changed <= {"asset", "materials", "bufferViews", "buffers", "images"}, changed
        assert after["asset"]["extras"] == {"author": "tests", "prompt": "{}"}  # the user's extras kept
        assert after["asset"]["generator"] == before["asset"]["generator"]
        for k, acc in enumerate(before["accessors"]):  # every accessor's data byte for byte
            assert _accessor_bytes(after, after_bin, k) == _accessor_bytes(before, before_bin, k), acc
        skin = after["materials"][0]
        assert skin["name"] == "Skin" and skin["extras"] == {"shader": "skin"}
        pbr = skin["pbrMetallicRoughness"]
        assert pbr["baseColorFactor"] == [1.0, 1.0, 1.0, 1.0]
        assert (pbr["metallicFactor"], pbr["roughnessFactor"]) == (0.1, 0.7)
        image = after["textures"][pbr["baseColorTexture"]["index"]]["source"]
        assert after["images"][image]["name"] == "skin_albedo" and len(after["images"]) == 1
        painted = np.asarray(_image(after, after_bin, image).convert("RGB"), dtype=np.float32) / 255
        assert np.abs(painted - texture.numpy()).max() <= 0.5 / 255 + 1e-6
        assert len(glb) < len(skinned.read_bytes()) + 3 * len(source.binary)  # the old image is not kept beside

    def test_validator_and_blender_find_the_rig(self, skinned, tmp_path):
        mesh = gloading.load_mesh(str(skinned))
        result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), "char")
        gltf_clients.assert_valid(result.paths[0])
        seen = gltf_clients.blender_import(result.paths[0])
        gltf_clients.assert_blender_finds_the_test_character(seen, 32)
        assert {"Camera", "Lamp"} <= set(seen["objects"])

    def test_a_shared_image_is_kept_and_a_new_one_added(self, skinned, tmp_path):
        doc, binary = gdoc.parse_glb(skinned.read_bytes())
        doc["materials"][0]["emissiveTexture"] = {"index": 0}  # the albedo also glows: it must stay
        path = tmp_path / "glow.glb"
        path.write_bytes(gdoc.glb_from(doc, binary))
        wb = gdoc.write_back(gdoc.read_document(str(path), torch.zeros(1, 2)), torch.rand(16, 16, 3))
        after, after_bin = gdoc.parse_glb(wb.glb)
        assert not wb.replaced_image and len(after["images"]) == 2 and len(after["textures"]) == 2
        assert after["materials"][0]["emissiveTexture"] == {"index": 0}
        assert after["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"]["index"] == 1
        assert after["textures"][1]["sampler"] == 0
        assert _image(after, after_bin, 0).size == (64, 64)
        out = tmp_path / "glow_00001_.glb"
        out.write_bytes(wb.glb)

    def test_a_primitive_without_material_gets_one(self, skinned, tmp_path):
        doc, binary = gdoc.parse_glb(skinned.read_bytes())
        del doc["meshes"][0]["primitives"][0]["material"]
        path = tmp_path / "bare.glb"
        path.write_bytes(gdoc.glb_from(doc, binary))
        wb = gdoc.write_back(gdoc.read_document(str(path), torch.zeros(1, 2)), torch.rand(16, 16, 3))
        after, _ = gdoc.parse_glb(wb.glb)
        new = after["meshes"][0]["primitives"][0]["material"]
        assert after["materials"][new]["pbrMetallicRoughness"]["baseColorTexture"]["texCoord"] == 0
        (tmp_path / "bare_00001_.glb").write_bytes(wb.glb)

    def test_alpha_of_a_cutout_material_is_kept(self, skinned, tmp_path):
        from PIL import Image

        doc, binary = gdoc.parse_glb(skinned.read_bytes())
        rgba = Image.new("RGBA", (8, 8), (10, 20, 30, 255))
        rgba.putpixel((0, 0), (10, 20, 30, 0))
        buf = io.BytesIO()
        rgba.save(buf, format="PNG")
        view = doc["bufferViews"][doc["images"][0]["bufferView"]]
        binary = binary + buf.getvalue()
        view["byteOffset"], view["byteLength"] = len(binary) - len(buf.getvalue()), len(buf.getvalue())
        doc["buffers"][0]["byteLength"] = len(binary)
        doc["materials"][0]["alphaMode"] = "MASK"
        path = tmp_path / "cutout.glb"
        path.write_bytes(gdoc.glb_from(doc, binary))
        wb = gdoc.write_back(gdoc.read_document(str(path), torch.zeros(1, 2)), torch.rand(16, 16, 3))
        after, after_bin = gdoc.parse_glb(wb.glb)
        alpha = np.asarray(_image(after, after_bin, 0).getchannel("A"))
        assert alpha.shape == (16, 16) and alpha[0, 0] < 128 and alpha[8, 8] == 255

    @pytest.mark.parametrize("mode", ["textured", "keep"])
    def test_a_material_shared_with_a_primitive_without_uvs_stays_readable(self, tmp_path, caplog, mode):
        """The painted material gains a base-colour texture; a primitive without UVs that shares it keeps a copy
        of it as it was (a texture needs TEXCOORD_0), or, charted by keep_if_valid, the painted one."""
        from comfyui_genesistex.gtex_core.gltf import accessors

        doc, binary = gdoc.parse_glb(skinned_asset.skinned_glb())
        doc["materials"][0]["pbrMetallicRoughness"].pop("baseColorTexture")  # a factor-only material
        buf = accessors.AccessorBuffer(doc, binary)
        plate = np.array([[2, 0, 0], [3, 0, 0], [2, 1, 0], [3, 1, 0]], np.float32)
        prim = {"attributes": {"POSITION": buf.add(plate, 5126, "VEC3", accessors.ARRAY_BUFFER, bounds=True)},
                "indices": buf.add(np.array([[0], [1], [2], [1], [3], [2]], np.uint16), 5123, "SCALAR",
                                   accessors.ELEMENT_ARRAY_BUFFER), "material": 0}
        doc["meshes"].append({"name": "Plate", "primitives": [prim]})
        doc["nodes"].append({"name": "Plate", "mesh": len(doc["meshes"]) - 1})
        doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
        doc["buffers"] = [{"byteLength": len(buf.data)}]
        path = tmp_path / "plate.glb"
        path.write_bytes(gdoc.glb_from(doc, bytes(buf.data)))
        gltf_clients.assert_valid(path)
        mesh, _ = guv.ensure_uvs(gloading.load_mesh(str(path)), mode)
        with caplog.at_level("INFO", logger="genesistex"):
            result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path / "out"), "plate")
        gltf_clients.assert_valid(result.paths[0])
        after, _ = gdoc.parse_glb(open(result.paths[0], "rb").read())
        [plate_prim] = after["meshes"][-1]["primitives"]
        plate_material = after["materials"][plate_prim["material"]]
        if mode == "textured":  # left as the file has it: the material as it was
            assert "baseColorTexture" not in plate_material["pbrMetallicRoughness"]
            assert plate_prim["material"] != after["meshes"][0]["primitives"][0]["material"]
            assert any("shared with 1 primitive(s) without UVs" in r.getMessage() for r in caplog.records)
        else:  # charted into the free space: painted with the rest
            assert "TEXCOORD_0" in plate_prim["attributes"] and "baseColorTexture" in plate_material[
                "pbrMetallicRoughness"]

    def test_gltf_with_files_beside_it_is_embedded(self, skinned, tmp_path):
        doc, binary = gdoc.parse_glb(skinned.read_bytes())
        view = doc["bufferViews"][doc["images"][0]["bufferView"]]
        png = binary[view["byteOffset"]:view["byteOffset"] + view["byteLength"]]
        (tmp_path / "albedo.png").write_bytes(png)
        (tmp_path / "data.bin").write_bytes(binary)
        doc["images"][0] = {"name": "skin_albedo", "uri": "albedo.png"}
        doc["buffers"] = [{"byteLength": len(binary), "uri": "data.bin"}]
        (tmp_path / "character.gltf").write_text(json.dumps(doc))
        mesh = gloading.load_mesh(str(tmp_path / "character.gltf"))
        assert gexport.write_back_applies(mesh)
        out = gexport.export_mesh(mesh, torch.rand(16, 16, 3), str(tmp_path / "out"), "char")
        after, after_bin = gdoc.parse_glb(open(out.paths[0], "rb").read())
        assert [n["name"] for n in after["nodes"]] == list(skinned_asset.NODE_NAMES)
        assert after["skins"] == doc["skins"] and after["animations"] == doc["animations"]
        assert "uri" not in after["buffers"][0] and _image(after, after_bin, 0).size == (16, 16)

    def test_references_outside_the_folder_fall_back_with_a_note(self, skinned, tmp_path):
        doc, binary = gdoc.parse_glb(skinned.read_bytes())
        (tmp_path / "data.bin").write_bytes(binary)
        inner = tmp_path / "inner"
        inner.mkdir()
        doc["buffers"] = [{"byteLength": len(binary), "uri": "data.bin"}]
        (inner / "x.gltf").write_text(json.dumps(doc))
        (inner / "data.bin").write_bytes(binary)  # trimesh reads this one; write-back is told the other
        doc["buffers"][0]["uri"] = "../data.bin"
        (inner / "y.gltf").write_text(json.dumps(doc))
        with pytest.raises(gdoc.GltfDocumentError, match="not a file inside the mesh's folder"):
            gdoc.read_document(str(inner / "y.gltf"), torch.zeros(1, 2))
        data_uri = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
        doc["buffers"][0]["uri"] = data_uri
        (inner / "z.gltf").write_text(json.dumps(doc))
        assert gdoc.read_document(str(inner / "z.gltf"), torch.zeros(1, 2)).binary[:len(binary)] == binary

    def test_damaged_documents_are_refused_by_name(self, tmp_path):
        bad = tmp_path / "bad.glb"
        bad.write_bytes(b"glTF" + (2).to_bytes(4, "little") + (40).to_bytes(4, "little") + b"\0" * 8)
        with pytest.raises(gdoc.GltfDocumentError, match="bad.glb"):
            gdoc.read_document(str(bad), torch.zeros(1, 2))


def _attribute(doc: dict, binary: bytes, index: int) -> np.ndarray:
    acc = doc["accessors"][index]
    dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    view = doc["bufferViews"][acc["bufferView"]]
    stride = view.get("byteStride", np.dtype(dtype).itemsize * width)
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    rows = [np.frombuffer(binary, dtype, width, start + k * stride) for k in range(acc["count"])]
    return np.stack(rows)


def _vertex_table(doc: dict, binary: bytes, prim: dict) -> dict[bytes, tuple]:
    """Each (position, normal) of a primitive -> its skin weights, joints and morph delta (bytes: exact)."""
    attrs = prim["attributes"]
    cols = [_attribute(doc, binary, attrs[k]) for k in ("POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0")]
    delta = _attribute(doc, binary, prim["targets"][0]["POSITION"])
    return {cols[0][i].tobytes() + cols[1][i].tobytes(): (cols[2][i].tobytes(), cols[3][i].tobytes(),
                                                         delta[i].tobytes()) for i in range(len(cols[0]))}


class TestReindexedWriteBack:
    """After an unwrap the painted primitive is re-indexed to the new layout; the rig, the animation, the morph
    target and the names stay, and every vertex keeps its weights, joints, normal and morph delta."""

    def test_the_rig_stays_and_every_vertex_keeps_its_weights(self, skinned, tmp_path):
        mesh = gloading.load_mesh(str(skinned))
        laid = guv.xatlas_unwrap(mesh, guv.UnwrapOptions(texture_size=128))
        assert laid.num_vertices != mesh.num_vertices and gexport.write_back_applies(laid)
        out = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(tmp_path / "out"), "char")
        before, before_bin = gdoc.parse_glb(skinned.read_bytes())
        after, after_bin = gdoc.parse_glb(open(out.paths[0], "rb").read())
        for key in ("nodes", "skins", "animations", "cameras", "extensions", "scenes", "extras"):
            assert after[key] == before[key], key
        for k, acc in enumerate(before["accessors"]):  # the rig's and the animation's data as it was
            assert _accessor_bytes(after, after_bin, k) == _accessor_bytes(before, before_bin, k), acc
        [old], [new] = before["meshes"][0]["primitives"], after["meshes"][0]["primitives"]
        assert after["meshes"][0]["name"] == before["meshes"][0]["name"]
        assert after["meshes"][0].get("extras") == before["meshes"][0].get("extras")
        assert set(new["attributes"]) == set(old["attributes"]) | {"TEXCOORD_1"}
        uv = _attribute(after, after_bin, new["attributes"]["TEXCOORD_0"])
        assert len(uv) == laid.num_vertices
        assert np.allclose(uv, np.column_stack([laid.uvs[:, 0], 1 - laid.uvs[:, 1]]), atol=1e-6)
        assert len(new["targets"]) == len(old["targets"]) == 1
        table = _vertex_table(before, before_bin, old)
        got = _vertex_table(after, after_bin, new)
        assert got and all(table[key] == value for key, value in got.items())  # weights follow their vertices
        # the file's own UVs moved to set 1, still the file's: a UV the file gives at that position and normal
        def keyed_uvs(doc, binary, prim, uv_set):
            pos, nrm, uv = (_attribute(doc, binary, prim["attributes"][k]) for k in ("POSITION", "NORMAL", uv_set))
            return [(pos[i].tobytes() + nrm[i].tobytes(), uv[i].tobytes()) for i in range(len(pos))]

        given = set(keyed_uvs(before, before_bin, old, "TEXCOORD_0"))
        assert all(pair in given for pair in keyed_uvs(after, after_bin, new, "TEXCOORD_1"))

    def test_validator_and_blender_find_the_rig_after_an_unwrap(self, skinned, tmp_path):
        laid = guv.xatlas_unwrap(gloading.load_mesh(str(skinned)), guv.UnwrapOptions(texture_size=128))
        result = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(tmp_path), "char")
        gltf_clients.assert_valid(result.paths[0])
        gltf_clients.assert_blender_finds_the_test_character(gltf_clients.blender_import(result.paths[0]), 32)

    def test_a_file_without_uvs_is_written_back_after_its_unwrap(self, tmp_path):
        """The truck scene without UVs: every part is unwrapped, the nodes and names come back as they were."""
        path = tmp_path / "truck.glb"
        scene_files.truck_glb(path, textured=False)
        mesh = gloading.load_mesh(str(path))
        assert mesh.uvs is None and mesh.vertex_origins is not None
        laid = guv.xatlas_unwrap(mesh, guv.UnwrapOptions(texture_size=128))
        out = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(tmp_path / "out"), "truck")
        before, _ = gdoc.parse_glb(path.read_bytes())
        after, _ = gdoc.parse_glb(open(out.paths[0], "rb").read())
        # the wheels, one mesh placed by two nodes, were made unique at load (each painted in its own texels):
        # one node keeps the file's mesh, the other gets a copy of the same name; nothing else of the tree changes
        wheels = {"WheelsFront", "WheelsBack"}
        assert [{k: v for k, v in n.items() if k != "mesh" or n["name"] not in wheels} for n in after["nodes"]] == \
               [{k: v for k, v in n.items() if k != "mesh" or n["name"] not in wheels} for n in before["nodes"]]
        nodes = {n["name"]: n for n in after["nodes"]}
        front, back = nodes["WheelsFront"]["mesh"], nodes["WheelsBack"]["mesh"]
        assert front != back and after["meshes"][front]["name"] == after["meshes"][back]["name"]
        assert after["meshes"][:len(before["meshes"])][0]["name"] == before["meshes"][0]["name"]
        placed = {n["mesh"] for n in after["nodes"] if "mesh" in n}
        assert len(placed) == 5
        prims = [p for k in placed for p in after["meshes"][k]["primitives"]]
        assert all("TEXCOORD_0" in p["attributes"] and "NORMAL" in p["attributes"] for p in prims)

    def test_tangents_are_dropped_and_named(self, skinned, tmp_path, caplog):
        doc, binary = gdoc.parse_glb(skinned.read_bytes())
        prim = doc["meshes"][0]["primitives"][0]
        n = doc["accessors"][prim["attributes"]["POSITION"]]["count"]
        tangents = np.tile(np.array([[1, 0, 0, 1]], np.float32), (n, 1))
        grown = binary + b"\0" * (-len(binary) % 16)
        doc["bufferViews"].append({"buffer": 0, "byteOffset": len(grown), "byteLength": tangents.nbytes})
        doc["accessors"].append({"bufferView": len(doc["bufferViews"]) - 1, "componentType": 5126, "count": n,
                                 "type": "VEC4"})
        prim["attributes"]["TANGENT"] = len(doc["accessors"]) - 1
        grown += tangents.tobytes()
        doc["buffers"][0]["byteLength"] = len(grown)
        path = tmp_path / "tangents.glb"
        path.write_bytes(gdoc.glb_from(doc, grown))
        mesh = gloading.load_mesh(str(path))
        assert any("drops the tangents of 1 primitive" in note for note in mesh.notes)  # Load Mesh's info
        laid = guv.xatlas_unwrap(mesh, guv.UnwrapOptions(texture_size=128))
        with caplog.at_level("INFO"):
            out = gexport.export_mesh(laid, torch.rand(16, 16, 3), str(tmp_path / "out"), "t")
        assert "TANGENT dropped from 1 primitive" in caplog.text
        after, _ = gdoc.parse_glb(open(out.paths[0], "rb").read())
        assert "TANGENT" not in after["meshes"][0]["primitives"][0]["attributes"]

    def test_a_material_shared_with_a_primitive_not_painted_is_rebuilt(self, skinned, tmp_path, caplog):
        mesh = gloading.load_mesh(str(skinned))
        laid = guv.xatlas_unwrap(mesh, guv.UnwrapOptions(texture_size=128))
        doc = copy.deepcopy(laid.source_document.document)
        doc["meshes"].append({"primitives": [dict(doc["meshes"][0]["primitives"][0])]})  # the same, not in the mesh
        other = laid.replace(source_document=gdoc.GltfSource(mesh.source, doc, laid.source_document.binary, None))
        with pytest.raises(gexport.ExportError, match="shared with a primitive .* would drop 1 skin"):
            gexport.glb_bytes(other, torch.rand(8, 8, 3))  # keep_rig 'strict': nothing is dropped
        with caplog.at_level("WARNING"):
            data = gexport.glb_bytes(other, torch.rand(8, 8, 3), allow_loss=True)
        assert "cannot be written into it" in caplog.text and "shared with a primitive" in caplog.text
        assert "skins" not in gdoc.parse_glb(data)[0]


def test_a_document_that_does_not_fit_together_is_rebuilt(skinned, tmp_path, caplog):
    doc, binary = gdoc.parse_glb(skinned.read_bytes())
    mesh = gloading.load_mesh(str(skinned))
    doc["materials"] = []  # the primitive names material 0, which is not there
    broken = gdoc.GltfSource(mesh.source, doc, binary, mesh.source_document.uvs)
    with pytest.raises(gdoc.GltfDocumentError, match="do not fit together"):
        gdoc.write_back(broken, torch.rand(8, 8, 3))
    lost = (f"1 skin, the animation '{skinned_asset.ANIMATION}', 1 morph target, 1 camera, the extension "
            "KHR_lights_punctual")
    with pytest.raises(gexport.ExportError, match=f"do not fit together.*would drop {lost} of your glTF; nothing "
                       "was written.* keep_rig to 'allow_loss'"):
        gexport.export_mesh(mesh.replace(source_document=broken), torch.rand(8, 8, 3), str(tmp_path), "strict")
    assert not list(tmp_path.glob("strict*"))
    with caplog.at_level("WARNING"):
        result = gexport.export_mesh(mesh.replace(source_document=broken), torch.rand(8, 8, 3), str(tmp_path), "x",
                                     allow_loss=True)
    # exactly what the rebuild loses, named where the user reads it: the export's report and the log
    assert result.report.startswith("rebuilt from the mesh (the texture cannot be written back into the file: its "
                                    "materials") and f"it drops {lost} of the file" in result.report
    assert result.report in caplog.text
    assert "skins" not in gdoc.parse_glb(open(result.paths[0], "rb").read())[0]


def test_textures_per_object_refuses_or_says_what_the_rebuild_drops(skinned, caplog):
    mesh = gloading.load_mesh(str(skinned))
    with pytest.raises(gexport.ExportError, match="textures 'per_object' rebuilds .* drop 1 skin.* textures 'atlas'"):
        gexport.glb_bytes(mesh, torch.rand(8, 8, 3), per_object=True)
    with caplog.at_level("WARNING"):
        made = gexport.glb_export(mesh, torch.rand(8, 8, 3), per_object=True, allow_loss=True)
    assert made.report.startswith("rebuilt from the mesh (textures 'per_object' rebuilds the file from the mesh): "
                                  "it drops 1 skin") and made.report in caplog.text


def test_a_written_back_export_reports_it(skinned, tmp_path):
    result = gexport.export_mesh(gloading.load_mesh(str(skinned)), torch.rand(8, 8, 3), str(tmp_path), "w")
    assert result.report.startswith(f"written back into character.glb (material {skinned_asset.MATERIAL};")


class TestRebuildLosses:
    def test_a_plain_document_loses_nothing_named(self):
        assert gdoc.rebuild_losses({"meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}]}) == []

    def test_maps_and_several_animations_are_counted(self):
        doc = {"animations": [{"name": "a"}, {"name": "b"}],
               "materials": [{"normalTexture": {"index": 0}, "pbrMetallicRoughness": {
                   "metallicRoughnessTexture": {"index": 1}}}]}
        assert gdoc.rebuild_losses(doc) == ["2 animations", "the metallicRoughness map", "the normal map"]


def test_a_written_back_file_without_normals_gets_smooth_ones(tmp_path):
    """The truck scene file has no NORMAL: its primitives get smooth ones, everything else stays."""
    path = tmp_path / "truck.glb"
    scene_files.truck_glb(path, textured=True)
    before, before_bin = gdoc.parse_glb(path.read_bytes())
    mesh = gloading.load_mesh(str(path))
    assert gexport.write_back_applies(mesh)
    out = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path / "out"), "truck")
    data = open(out.paths[0], "rb").read()
    after, after_bin = gdoc.parse_glb(data)
    assert after["nodes"] == before["nodes"]
    for k in range(len(before["accessors"])):
        assert _accessor_bytes(after, after_bin, k) == _accessor_bytes(before, before_bin, k)
    for pos, nrm in _exported_normals(data):
        assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
        outward = ((pos - pos.mean(axis=0)) * nrm).sum(axis=1) > 0
        assert outward.mean() > 0.8
