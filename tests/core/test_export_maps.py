"""Export GLB's material maps: metallic-roughness (occlusion packed into its R), normal, occlusion and emissive
written into the user's own document (its rig kept, its own maps kept where a channel is not given) and into
rebuilt files; factors made neutral where a map is given; Blender wires them to the shader."""

from __future__ import annotations

import io

import gltf_clients
import numpy as np
import pytest
import torch
from PIL import Image

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.headless.testing import skinned_asset
from comfyui_genesistex.nodes import export_nodes


def _maps(size: int = 32) -> dict:
    g = torch.linspace(0, 1, size)
    mr = torch.stack([torch.zeros(size, size), g[:, None].expand(size, size), g[None, :].expand(size, size)], -1)
    return {"metallic_roughness": mr, "occlusion": torch.full((size, size, 3), 0.75),
            "normal": torch.tensor([0.5, 0.5, 1.0]).expand(size, size, 3).clone(),
            "emissive": torch.tensor([1.0, 0.2, 0.0]).expand(size, size, 3).clone()}


def _image(doc: dict, binary: bytes, texture: int) -> np.ndarray:
    view = doc["bufferViews"][doc["images"][doc["textures"][texture]["source"]]["bufferView"]]
    start = view.get("byteOffset", 0)
    return np.asarray(Image.open(io.BytesIO(binary[start:start + view["byteLength"]])).convert("RGB"))


@pytest.fixture
def character(tmp_path):
    path = tmp_path / "character.glb"
    path.write_bytes(skinned_asset.skinned_glb())
    return path


class TestWrittenBack:
    def test_every_map_is_set_with_neutral_factors_and_the_rig_kept(self, character, tmp_path):
        mesh = gloading.load_mesh(str(character))
        result = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), "m", maps=_maps())
        assert "material maps written: metallic_roughness, occlusion, normal, emissive" in result.report
        glb = open(result.paths[0], "rb").read()
        doc, binary = gdoc.parse_glb(glb)
        material = doc["materials"][0]
        pbr = material["pbrMetallicRoughness"]
        assert pbr["metallicFactor"] == pbr["roughnessFactor"] == 1.0 and material["emissiveFactor"] == [1, 1, 1]
        orm = pbr["metallicRoughnessTexture"]["index"]
        assert material["occlusionTexture"]["index"] == orm  # one ORM image
        packed = _image(doc, binary, orm)
        assert np.abs(packed[..., 0].astype(int) - 191).max() <= 1  # occlusion 0.75 in R
        assert packed[-1, 0, 1] > 250 and packed[0, -1, 2] > 250  # roughness G down the rows, metallic B across
        assert tuple(_image(doc, binary, material["normalTexture"]["index"])[0, 0]) == (128, 128, 255)
        before, _ = gdoc.parse_glb(character.read_bytes())
        for key in ("nodes", "skins", "animations"):
            assert doc[key] == before[key], key
        assert doc["accessors"][:len(before["accessors"])] == before["accessors"]
        [prim] = doc["meshes"][0]["primitives"]
        tangent = prim["attributes"].pop("TANGENT")  # the normal map's frame, written with it
        assert doc["meshes"] == before["meshes"] and doc["accessors"][tangent]["type"] == "VEC4"
        gltf_clients.assert_valid(result.paths[0])
        seen = gltf_clients.blender_import(result.paths[0])
        gltf_clients.assert_blender_finds_the_test_character(seen, 32)
        wired = seen["meshes"]["BodyMesh"]["shader_inputs"][skinned_asset.MATERIAL]
        assert wired["Roughness"] and wired["Metallic"] and wired["Normal"] == "NORMAL_MAP" and wired["Normal Map"]
        assert wired["Emission Color"]

    def test_a_channel_not_given_keeps_the_files_own(self, character, tmp_path):
        doc, binary = gdoc.parse_glb(character.read_bytes())
        mesh = gloading.load_mesh(str(character))
        out = gexport.export_mesh(mesh, torch.rand(16, 16, 3), str(tmp_path), "n",
                                  maps={"normal": _maps(16)["normal"]})
        after, _ = gdoc.parse_glb(open(out.paths[0], "rb").read())
        pbr = after["materials"][0]["pbrMetallicRoughness"]
        assert "metallicRoughnessTexture" not in pbr and pbr["metallicFactor"] == 0.1  # as the file had them
        assert "normalTexture" in after["materials"][0]
        gltf_clients.assert_valid(out.paths[0])

    def test_after_an_unwrap_the_maps_read_the_new_uvs(self, character, tmp_path):
        mesh, _ = guv.ensure_uvs(gloading.load_mesh(str(character)), "xatlas", guv.UnwrapOptions(texture_size=128))
        out = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), "u", maps=_maps())
        after, _ = gdoc.parse_glb(open(out.paths[0], "rb").read())
        material = after["materials"][0]
        assert material["normalTexture"]["texCoord"] == 0
        assert material["pbrMetallicRoughness"]["metallicRoughnessTexture"]["texCoord"] == 0
        gltf_clients.assert_valid(out.paths[0])

    def test_tiles_get_their_part_of_each_map(self, tmp_path):
        path = tmp_path / "headed.glb"
        path.write_bytes(skinned_asset.skinned_glb(head=True))
        mesh = gloading.load_mesh(str(path))
        out = gexport.export_mesh(mesh, mesh.texture, str(tmp_path), "t", maps=_maps(mesh.texture.shape[0]))
        doc, binary = gdoc.parse_glb(open(out.paths[0], "rb").read())
        for material in doc["materials"]:
            tile = next(t for t in mesh.material_tiles if t.name == material["name"])
            normal = _image(doc, binary, material["normalTexture"]["index"])
            assert normal.shape[:2] == (tile.size[1], tile.size[0])  # the material's own size
        gltf_clients.assert_valid(out.paths[0])


def _spot(mesh_path):
    return guv.ensure_uvs(gloading.load_mesh(mesh_path("spot.obj")), "xatlas", guv.UnwrapOptions(texture_size=128))[0]


class TestRebuilt:
    def test_a_rebuilt_file_has_the_maps(self, mesh_path, tmp_path):
        mesh = _spot(mesh_path)
        out = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), "r", maps=_maps())
        doc, _ = gdoc.parse_glb(open(out.paths[0], "rb").read())
        [material] = doc["materials"]
        assert {"normalTexture", "occlusionTexture", "emissiveTexture"} <= set(material)
        assert "metallicRoughnessTexture" in material["pbrMetallicRoughness"]
        gltf_clients.assert_valid(out.paths[0])
        wired = gltf_clients.blender_import(out.paths[0])["meshes"]
        [inputs] = [m["shader_inputs"] for m in wired.values()]
        assert all(v.get("Roughness") and v.get("Normal") == "NORMAL_MAP" for v in inputs.values())

    def test_the_tangent_frame_is_the_one_blender_computes(self, mesh_path, tmp_path):
        """Blender's importer does not read TANGENT: it reads a normal map in the MikkTSpace frame it computes.
        The frame the bake and the file use must be that one, or the map tilts the normals in Blender."""
        out = gexport.export_mesh(_spot(mesh_path), torch.rand(32, 32, 3), str(tmp_path), "t", maps=_maps())
        agree = gltf_clients.blender_tangent_agreement(out.paths[0])
        assert agree["loops"] > 15000 and agree["handedness"] == 1.0
        assert agree["mean_deg"] < 0.5 and agree["p99_deg"] < 3.0

    def test_per_object_refuses_maps(self, mesh_path, tmp_path):
        mesh = _spot(mesh_path)
        with pytest.raises(gexport.ExportError, match="material maps with textures 'atlas'"):
            gexport.glb_bytes(mesh, torch.rand(8, 8, 3), per_object=True, maps=_maps(8))


class TestNode:
    def test_the_node_takes_the_maps_and_reports_them(self, character, tmp_path, monkeypatch):
        from comfyui_genesistex.nodes import _host

        monkeypatch.setattr(_host, "output_directory", lambda: str(tmp_path))
        mesh = gloading.load_mesh(str(character))
        maps = {k: v[None] for k, v in _maps().items()}
        out = export_nodes.GTexExportGLB().export(mesh, torch.rand(1, 32, 32, 3), "maps", True, False, **maps)
        assert "material maps written" in out["result"][1]
        doc, _ = gdoc.parse_glb((tmp_path / out["result"][0]).read_bytes())
        assert "normalTexture" in doc["materials"][0]

    def test_a_batch_of_maps_is_refused(self, character, tmp_path, monkeypatch):
        from comfyui_genesistex.nodes import _host

        monkeypatch.setattr(_host, "output_directory", lambda: str(tmp_path))
        mesh = gloading.load_mesh(str(character))
        with pytest.raises(export_nodes.NodeInputError, match="normal holds a batch of 2"):
            export_nodes.GTexExportGLB().export(mesh, torch.rand(1, 8, 8, 3), "b", False, False,
                                                normal=torch.rand(2, 8, 8, 3))


class TestVertexTangents:
    def test_a_quad_laid_along_u_has_its_tangent_along_x(self):
        from comfyui_genesistex.gtex_core.geometry.tangents import vertex_tangents

        p = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
        n = np.tile([0.0, 0.0, 1.0], (4, 1))
        f = np.array([[0, 1, 2], [0, 2, 3]])
        t = vertex_tangents(p, n, p[:, :2], f)
        assert np.allclose(t, [[1, 0, 0, 1]] * 4, atol=1e-6)
        mirrored = vertex_tangents(p, n, np.c_[1 - p[:, 0], p[:, 1]], f)  # u runs the other way
        assert np.allclose(mirrored, [[-1, 0, 0, -1]] * 4, atol=1e-6)

    def test_degenerate_uvs_still_give_a_unit_tangent_across_the_normal(self):
        from comfyui_genesistex.gtex_core.geometry.tangents import vertex_tangents

        p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
        n = np.tile([0.0, 0.0, 1.0], (3, 1))
        t = vertex_tangents(p, n, np.zeros((3, 2)), np.array([[0, 1, 2]]))
        assert np.allclose(np.linalg.norm(t[:, :3], axis=1), 1) and np.allclose(t[:, :3] @ [0, 0, 1], 0)


class TestObj:
    def test_the_mtl_names_each_map_and_blender_wires_them(self, mesh_path, tmp_path):
        mesh = _spot(mesh_path)
        out = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), "o", formats=("glb", "obj"),
                                  maps=_maps())
        names = [p.rsplit("/", 1)[-1] for p in out.relative]
        assert names == ["o_00001_.glb", "o_00001_.obj", "o_00001_.mtl", "o_00001_.png", "o_00001_.roughness.png",
                         "o_00001_.metallic.png", "o_00001_.normal.png", "o_00001_.emissive.png"]
        mtl = (tmp_path / "o_00001_.mtl").read_text().splitlines()
        for line in ("map_Kd o_00001_.png", "map_Pr o_00001_.roughness.png", "map_Pm o_00001_.metallic.png",
                     "norm o_00001_.normal.png", "map_Bump -bm 1 o_00001_.normal.png", "map_Ke o_00001_.emissive.png",
                     "Ke 1 1 1"):
            assert line in mtl
        rough = np.asarray(Image.open(tmp_path / "o_00001_.roughness.png").convert("RGB")).astype(int)
        metal = np.asarray(Image.open(tmp_path / "o_00001_.metallic.png").convert("RGB")).astype(int)
        expect = (_maps()["metallic_roughness"].numpy() * 255 + 0.5).astype(int)
        assert np.array_equal(rough[..., 0], expect[..., 1]) and np.array_equal(rough[..., 2], expect[..., 1])
        assert np.array_equal(metal[..., 1], expect[..., 2])  # grey images of G (roughness) and B (metallic)
        assert "map_Pr, map_Pm, norm, map_Ke" in out.report and "occlusion has no MTL statement" in out.report
        seen = gltf_clients.blender_import(tmp_path / "o_00001_.obj")
        [wired] = [m["shader_inputs"] for m in seen["meshes"].values()]
        [inputs] = wired.values()
        assert inputs["Roughness"] == "o_00001_.roughness.png" and inputs["Metallic"] == "o_00001_.metallic.png"
        assert inputs["Normal"] == "NORMAL_MAP" and inputs["Normal Map"] == "o_00001_.normal.png"
        assert inputs["Emission Color"] == "o_00001_.emissive.png"

    def test_without_maps_the_mtl_has_the_base_colour_only(self, mesh_path, tmp_path):
        out = gexport.export_mesh(_spot(mesh_path), torch.rand(16, 16, 3), str(tmp_path), "b", formats=("obj",))
        assert len(out.paths) == 3
        mtl = (tmp_path / "b_00001_.mtl").read_text()
        assert "map_Kd b_00001_.png" in mtl and "map_Pr" not in mtl and "norm" not in mtl
