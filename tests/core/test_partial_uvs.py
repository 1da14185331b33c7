"""Files whose UVs are partial: the textured parts keep their own layout, the parts without UVs get charts in its
free space, and the export writes only those parts anew into the user's file (the character with a "Visor" that has
no UVs, in a factor-only glass material)."""

from __future__ import annotations

import gltf_clients
import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.uv import partial as uv_partial
from comfyui_genesistex.headless.testing import skinned_asset

OPTIONS = guv.UnwrapOptions(texture_size=256)


@pytest.fixture(scope="module")
def visored(tmp_path_factory):
    path = tmp_path_factory.mktemp("partial") / "character.glb"
    path.write_bytes(skinned_asset.skinned_glb(visor=True))
    return path


@pytest.fixture(scope="module")
def loaded(visored):
    return gloading.load_mesh(str(visored))


def _rows(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """An accessor's data as (count, item bytes)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    item = {5126: 4, 5125: 4, 5123: 2, 5121: 1}[acc["componentType"]] * {
        "SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    stride = view.get("byteStride", item)
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    raw = np.frombuffer(binary, np.uint8, count=stride * (acc["count"] - 1) + item, offset=start)
    return np.stack([raw[k * stride:k * stride + item] for k in range(acc["count"])])


class TestLargestFreeSquare:
    def test_golden(self):
        occupied = np.zeros((8, 8), dtype=bool)
        occupied[:, :3] = True  # a free 8 x 5 block on the right: its largest square has side 5, at the top
        assert uv_partial.largest_free_square(occupied) == (0, 3, 5)
        occupied[0, 7] = True
        assert uv_partial.largest_free_square(occupied) == (1, 3, 5)

    def test_full_and_empty(self):
        assert uv_partial.largest_free_square(np.ones((4, 4), dtype=bool))[2] == 0
        assert uv_partial.largest_free_square(np.zeros((6, 4), dtype=bool)) == (0, 0, 4)


def test_islands_smaller_than_a_cell_still_occupy_it():
    """A kept island between the free-space grid's cell centres (a bolt at 4096²) still counts as occupied, so the
    new charts are not packed over it."""
    uvs = torch.tensor([[0.5001, 0.5001], [0.5020, 0.5001], [0.5001, 0.5020]])
    occupied = uv_partial._occupied_cells(uvs, torch.tensor([[0, 1, 2]]), 256)
    assert int(occupied.sum()) >= 1 and bool(occupied[127, 128])  # row 0 is v = 1: v 0.5 is row 127.97
    sliver = torch.tensor([[0.1, 0.3001], [0.9, 0.3001], [0.9, 0.3003]])  # long and thinner than a cell
    occupied = uv_partial._occupied_cells(sliver, torch.tensor([[0, 1, 2]]), 256)
    assert int(occupied.sum()) >= int(0.8 * 256 * 0.8)


class TestCompletePartialUVs:
    def test_loading_keeps_the_partial_layout_and_names_the_part(self, loaded):
        assert loaded.uvs is None and loaded.partial_uvs is not None
        assert loaded.partial_uvs.missing == (skinned_asset.VISOR,)
        assert loaded.partial_uvs.texture is not None  # the body's own image, kept with its UVs
        assert any("have no UVs ('Visor')" in note for note in loaded.notes)
        assert not guv.check_existing_uvs(loaded).valid

    def test_textured_parts_keep_their_uvs_the_rest_is_charted_in_free_space(self, loaded):
        laid, report = guv.ensure_uvs(loaded, "keep", OPTIONS)
        assert "kept the file's own UVs" in report and "'Visor'" in report
        assert guv.check_existing_uvs(laid).valid  # one layout, no chart overlaps another
        assert laid.partial_uvs is None
        assert laid.num_faces == loaded.num_faces and torch.equal(laid.scene.face_part, loaded.scene.face_part)
        body, visor = (laid.part_faces[n.part] for n in sorted(laid.scene.nodes, key=lambda n: n.name)
                       if n.part >= 0)
        # every body vertex has the UV the file gave it, at the same position
        given = torch.isfinite(loaded.partial_uvs.uvs).all(dim=1)
        before = {(tuple(p), tuple(u)) for p, u in zip(loaded.vertices[given].tolist(),
                                                       loaded.partial_uvs.uvs[given].tolist())}
        used = torch.unique(laid.faces[body])
        assert {(tuple(p), tuple(u)) for p, u in zip(laid.vertices[used].tolist(), laid.uvs[used].tolist())} == before
        # the visor's charts lie in [0, 1] away from the body's texels
        charted = torch.unique(laid.faces[visor])
        assert bool((laid.uvs[charted] >= 0).all() and (laid.uvs[charted] <= 1).all())
        assert laid.vertex_origins is not None and laid.normals is not None

    def test_the_charts_show_their_parts_colour_in_the_files_texture(self, loaded):
        from comfyui_genesistex.gtex_core import render as grender

        laid, _ = guv.ensure_uvs(loaded, "keep", OPTIONS)
        file_texture = loaded.partial_uvs.texture
        assert laid.texture.shape == file_texture.shape
        h, w = file_texture.shape[:2]
        [visor] = [n.part for n in laid.scene.nodes if n.name == skinned_asset.VISOR]
        owner = grender.rasterize_uv(laid, w, h).face_id
        on_visor = torch.isin(owner, laid.part_faces[visor])
        on_body = (owner >= 0) & ~on_visor
        assert int(on_visor.sum()) > 0
        linear = torch.tensor([51, 102, 230]).double() / 255.0  # the glass material's base colour factor (linear)
        glass = torch.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055).float()
        assert torch.allclose(laid.texture[on_visor], glass.expand(int(on_visor.sum()), 3), atol=1e-6)
        assert torch.equal(laid.texture[on_body], file_texture[on_body])  # the body's texels as the file has them
        changed = (laid.texture != file_texture).any(dim=-1)
        assert not bool((changed & on_body).any())

    def test_export_writes_only_the_charted_part_anew(self, visored, loaded, tmp_path):
        laid, _ = guv.ensure_uvs(loaded, "keep", OPTIONS)
        assert gexport.write_back_applies(laid)
        out = gexport.export_mesh(laid, torch.rand(64, 64, 3), str(tmp_path), "char")
        before, before_bin = gdoc.parse_glb(visored.read_bytes())
        after, after_bin = gdoc.parse_glb(open(out.paths[0], "rb").read())
        for key in ("nodes", "skins", "animations", "cameras", "extensions", "scenes", "extras"):
            assert after[key] == before[key], key
        assert after["meshes"][0] == before["meshes"][0]  # the body: its own accessors, untouched
        for k in range(len(before["accessors"])):
            assert np.array_equal(_rows(after, after_bin, k), _rows(before, before_bin, k))
        [visor] = after["meshes"][1]["primitives"]
        assert set(visor["attributes"]) == {"POSITION", "NORMAL", "TEXCOORD_0"}
        uv = _rows(after, after_bin, visor["attributes"]["TEXCOORD_0"]).view(np.float32)
        [part] = [n.part for n in laid.scene.nodes if n.name == skinned_asset.VISOR]
        charted = torch.unique(laid.faces[laid.part_faces[part]])
        assert len(uv) == len(charted)
        assert np.allclose(uv, np.column_stack([laid.uvs[charted, 0], 1 - laid.uvs[charted, 1]]), atol=1e-6)
        glass = after["materials"][1]
        assert glass["name"] == skinned_asset.GLASS and glass["alphaMode"] == "BLEND"
        pbr = glass["pbrMetallicRoughness"]
        assert pbr["baseColorFactor"] == [1.0, 1.0, 1.0, 0.5]  # neutral, its alpha kept
        assert pbr["baseColorTexture"]["index"] == after["materials"][0]["pbrMetallicRoughness"][
            "baseColorTexture"]["index"]  # the one painted texture

    def test_validator_and_blender_see_the_painted_visor(self, loaded, tmp_path):
        laid, _ = guv.ensure_uvs(loaded, "keep", OPTIONS)
        out = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(tmp_path), "char")
        gltf_clients.assert_valid(out.paths[0])
        seen = gltf_clients.blender_import(out.paths[0])
        assert seen["armatures"] == {"Armature": ["Bone_Root", "Bone_Tip"]}
        assert seen["actions"] == [skinned_asset.ANIMATION]
        assert seen["meshes"][skinned_asset.VISOR]["materials"][skinned_asset.GLASS][1] == [32, 32]
        assert seen["meshes"][skinned_asset.VISOR]["smooth_share"] == 1.0

    def test_no_free_space_unwraps_everything_with_the_reason(self, loaded, monkeypatch, caplog):
        monkeypatch.setattr(uv_partial, "MIN_FREE_SIDE", 0.9)
        with caplog.at_level("WARNING"):
            laid, report = guv.ensure_uvs(loaded, "keep", OPTIONS)
        assert "unwrapped with xatlas because the file's UV layout has no free square" in report
        assert "not keeping its partial UVs" in caplog.text
        assert laid.uvs is not None and laid.texture is None and guv.check_existing_uvs(laid).valid

    def test_overlapping_kept_charts_unwrap_everything(self, loaded):
        uvs = loaded.partial_uvs.uvs.clone()
        given = torch.isfinite(uvs).all(dim=1)
        uvs[given] = (uvs[given] * 3).remainder(1.0)  # the layout folded onto itself three times: charts overlap
        folded = loaded.replace(partial_uvs=gmesh.PartialUVs(uvs, None, (skinned_asset.VISOR,)))
        with pytest.raises(uv_partial.PartialLayoutError, match="not valid for baking.*overlap"):
            uv_partial.complete_partial_uvs(folded, OPTIONS)

    def test_xatlas_mode_lays_out_everything_anew(self, loaded, tmp_path):
        laid, report = guv.ensure_uvs(loaded, "xatlas", OPTIONS)
        assert report == "unwrapped with xatlas (mode: always)" and laid.partial_uvs is None
        out = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(tmp_path), "char")
        after, _ = gdoc.parse_glb(open(out.paths[0], "rb").read())
        assert "TEXCOORD_1" in after["meshes"][0]["primitives"][0]["attributes"]  # the body re-indexed too


def test_an_obj_with_a_part_without_uvs_keeps_the_others(tmp_path):
    """An OBJ whose crate has UVs and whose pane (its own object and material, a diffuse colour) has none: the
    crate keeps its UVs, the pane is charted in the free space and shows its colour; the OBJ export names both
    objects and both materials and reads back with one valid layout."""
    from PIL import Image

    from comfyui_genesistex.headless.testing import scene_files

    Image.fromarray(scene_files.quarter_image(), "RGB").save(tmp_path / "crate.png")
    (tmp_path / "m.mtl").write_text("newmtl wood\nmap_Kd crate.png\nnewmtl pane\nKd 0.2 0.4 0.9\n")
    lines = ["mtllib m.mtl", "v 0 0 0", "v 1 0 0", "v 1 1 0", "v 0 1 0", "v 0 0 1", "v 1 0 1", "v 1 1 1",
             "vt 0 0", "vt 0.4 0", "vt 0.4 0.4", "vt 0 0.4", "o Crate", "usemtl wood", "f 1/1 2/2 3/3",
             "f 1/1 3/3 4/4", "o Pane", "usemtl pane", "f 5 6 7"]
    (tmp_path / "crate.obj").write_text("\n".join(lines) + "\n")
    mesh = gloading.load_mesh(str(tmp_path / "crate.obj"))
    assert mesh.uvs is None and mesh.partial_uvs.missing == ("Pane",)
    laid, report = guv.ensure_uvs(mesh, "keep", OPTIONS)
    assert "kept the file's own UVs" in report and guv.check_existing_uvs(laid).valid
    [crate] = [n.part for n in laid.scene.nodes if n.name == "Crate"]
    crate_uvs = laid.uvs[torch.unique(laid.faces[laid.part_faces[crate]])]
    assert {tuple(round(x, 6) for x in uv) for uv in crate_uvs.tolist()} == {(0, 0), (0.4, 0), (0.4, 0.4), (0, 0.4)}
    payloads = gexport.obj_payloads(laid, laid.texture, "again")
    obj = payloads["obj"].decode().splitlines()
    assert [line for line in obj if line.startswith(("o ", "usemtl"))] == ["o Crate", "usemtl wood", "o Pane",
                                                                            "usemtl pane"]
    for ext, data in payloads.items():
        (tmp_path / f"again.{ext}").write_bytes(data)
    again = gloading.load_mesh(str(tmp_path / "again.obj"))
    assert again.uvs is not None and guv.check_existing_uvs(again).valid
    with pytest.raises(guv.UVError, match="needs a glTF/GLB file"):
        guv.ensure_uvs(mesh, "textured", OPTIONS)


class TestTexturedPartsOnly:
    def test_only_the_textured_parts_are_painted_and_the_rest_is_left_as_it_was(self, visored, loaded, tmp_path):
        laid, report = guv.ensure_uvs(loaded, "textured", OPTIONS)
        assert "painting only the parts that have them: 'Visor' left as the file has them" in report
        [visor] = [n.part for n in laid.scene.nodes if n.name == skinned_asset.VISOR]
        assert laid.part_faces[visor].numel() == 0 and laid.num_faces < loaded.num_faces
        assert guv.check_existing_uvs(laid).valid and len(laid.materials.face_material) == laid.num_faces
        out = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(tmp_path), "char")
        before, before_bin = gdoc.parse_glb(visored.read_bytes())
        after, after_bin = gdoc.parse_glb(open(out.paths[0], "rb").read())
        assert after["meshes"] == before["meshes"] and after["nodes"] == before["nodes"]
        assert after["materials"][1] == before["materials"][1]  # the glass as it was: no texture, its colour
        assert "baseColorTexture" in after["materials"][0]["pbrMetallicRoughness"]
        for k in range(len(before["accessors"])):
            assert np.array_equal(_rows(after, after_bin, k), _rows(before, before_bin, k))
        gltf_clients.assert_valid(out.paths[0])

    def test_exports_that_would_lose_the_unpainted_parts_are_refused(self, loaded, tmp_path):
        laid, _ = guv.ensure_uvs(loaded, "textured", OPTIONS)
        assert laid.unpainted_parts == (skinned_asset.VISOR,)
        for kwargs in ({"formats": ("glb", "obj")}, {"per_object": True}):
            with pytest.raises(gexport.ExportError, match="'Visor' were left out of the painting"):
                gexport.export_mesh(laid, torch.rand(16, 16, 3), str(tmp_path), "char", **kwargs)
        assert not list(tmp_path.iterdir())  # refused before anything was written
        broken = laid.replace(source_document=gdoc.GltfSource(laid.source, {"asset": {"version": "2.0"},
                                                                            "materials": []}, b"", None))
        with pytest.raises(gexport.ExportError, match="would lose 'Visor'"):
            gexport.glb_bytes(broken, torch.rand(16, 16, 3))

    def test_refused_where_it_cannot_keep_the_other_parts(self, loaded, mesh_path, tmp_path):
        with pytest.raises(guv.UVError, match="needs a glTF/GLB file"):
            guv.ensure_uvs(loaded.replace(source_document=None), "textured", OPTIONS)
        with pytest.raises(guv.UVError, match="has no UVs: no part is textured"):
            guv.ensure_uvs(gloading.load_mesh(str(mesh_path("teapot.obj"))), "textured", OPTIONS)
        with pytest.raises(guv.UVError, match="UVs cannot be kept.*leave"):
            guv.ensure_uvs(gloading.load_mesh(str(mesh_path("spot.obj"))), "textured", OPTIONS)
        whole = tmp_path / "whole.glb"
        whole.write_bytes(skinned_asset.skinned_glb())
        mesh = gloading.load_mesh(str(whole))
        assert guv.ensure_uvs(mesh, "textured", OPTIONS)[0] is mesh  # every part has UVs: as it is
