"""One texture per material kept: a character whose body and head each have their own image is painted as tiles of
one atlas and written back with each material's image at its own size, in the file's own UVs."""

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
from comfyui_genesistex.gtex_core.geometry import MaterialTile
from comfyui_genesistex.gtex_core.loading import tiles as gtiles
from comfyui_genesistex.gtex_core.uv import material_tiles
from comfyui_genesistex.headless.testing import skinned_asset


@pytest.fixture
def character(tmp_path):
    path = tmp_path / "character.glb"
    path.write_bytes(skinned_asset.skinned_glb(head=True))
    return path


def _images(glb: bytes) -> tuple[dict, dict[str, np.ndarray]]:
    """The document and material name -> its base-colour image (H, W, 3) uint8."""
    doc, binary = gdoc.parse_glb(glb)
    out = {}
    for material in doc["materials"]:
        texture = doc["textures"][material["pbrMetallicRoughness"]["baseColorTexture"]["index"]]
        view = doc["bufferViews"][doc["images"][texture["source"]]["bufferView"]]
        start = view.get("byteOffset", 0)
        out[material["name"]] = np.asarray(Image.open(io.BytesIO(binary[start:start + view["byteLength"]]))
                                           .convert("RGB"))
    return doc, out


def _texcoords(glb: bytes) -> list[bytes]:
    doc, binary = gdoc.parse_glb(glb)
    out = []
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            acc = doc["accessors"][prim["attributes"]["TEXCOORD_0"]]
            view = doc["bufferViews"][acc["bufferView"]]
            start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
            out.append(binary[start:start + 8 * acc["count"]])
    return out


class TestPackTiles:
    @pytest.mark.parametrize("sizes", [[(64, 64), (96, 64)], [(2048, 2048), (1024, 1024), (1024, 512), (256, 256)],
                                       [(100, 700), (700, 100), (300, 300)]])
    def test_tiles_lie_apart_inside_the_square_at_their_own_density(self, sizes):
        rects, side = gtiles.pack_tiles(sizes)
        gap = gtiles.MIN_GAP / side
        for (u0, v0, du, dv), (w, h) in zip(rects, sizes):
            assert 0 <= u0 and u0 + du <= 1 + 1e-9 and 0 <= v0 and v0 + dv <= 1 + 1e-9
            assert du * side == pytest.approx(w) and dv * side == pytest.approx(h)  # one density for all
        for a in range(len(rects)):
            for b in range(a + 1, len(rects)):
                (ua, va, dua, dva), (ub, vb, dub, dvb) = rects[a], rects[b]
                apart = (ua + dua + gap <= ub + 1e-9 or ub + dub + gap <= ua + 1e-9
                         or va + dva + gap <= vb + 1e-9 or vb + dvb + gap <= va + 1e-9)
                assert apart, (rects[a], rects[b])

    def test_the_square_is_not_much_larger_than_the_images(self):
        sizes = [(1024, 1024)] * 4
        _, side = gtiles.pack_tiles(sizes)
        assert side ** 2 < 1.5 * sum(w * h for w, h in sizes)


class TestTileImages:
    def test_a_tile_comes_back_as_the_image_it_was_made_from(self):
        rng = np.random.default_rng(0)
        image = rng.integers(0, 256, (64, 96, 3), dtype=np.uint8)
        atlas = torch.zeros(200, 200, 3)
        atlas[200 - 100 - 64:200 - 100, 40:136] = torch.from_numpy(image).float() / 255
        tile = MaterialTile((40 / 200, 100 / 200, 96 / 200, 64 / 200), (96, 64), (0,), "Face")
        [back] = material_tiles.tile_images(atlas, (tile,))
        assert back.shape == (64, 96, 3) and np.abs(back.astype(int) - image).max() <= 1

    def test_rows_are_resampled_in_steps(self, monkeypatch):
        monkeypatch.setattr(material_tiles, "ROWS_PER_STEP", 7)
        atlas = torch.linspace(0, 1, 50)[:, None, None].expand(50, 50, 3).contiguous()
        tile = MaterialTile((0.0, 0.0, 1.0, 1.0), (20, 30), (), "x")
        [a] = material_tiles.tile_images(atlas, (tile,))
        monkeypatch.setattr(material_tiles, "ROWS_PER_STEP", 512)
        [b] = material_tiles.tile_images(atlas, (tile,))
        assert np.array_equal(a, b) and a[0, 0, 0] < a[-1, 0, 0]  # row 0 is v = 1, the atlas's first row


class TestOneTexturePerMaterial:
    def test_each_material_keeps_its_uv_space_as_a_tile(self, character):
        mesh = gloading.load_mesh(str(character))
        tiles = {t.name: t for t in mesh.material_tiles}
        assert set(tiles) == {skinned_asset.MATERIAL, skinned_asset.FACE}
        assert tiles[skinned_asset.MATERIAL].materials == (0,) and tiles[skinned_asset.FACE].materials == (1,)
        assert tiles[skinned_asset.FACE].size == skinned_asset.FACE_IMAGE_SIZE
        kept, report = guv.ensure_uvs(mesh, "keep")
        assert kept.uvs is mesh.uvs and kept.material_tiles == mesh.material_tiles and report.startswith("kept")
        assert any("2 materials, each with its own texture" in note for note in mesh.notes)

    def test_written_back_with_each_image_at_its_own_size_in_the_files_uvs(self, character, tmp_path):
        mesh = gloading.load_mesh(str(character))
        result = gexport.export_mesh(mesh, mesh.texture, str(tmp_path), "same")
        glb = open(result.paths[0], "rb").read()
        doc, images = _images(glb)
        _, before = _images(character.read_bytes())
        assert len(doc["images"]) == 2 and len(doc["textures"]) == 2  # replaced in place, none added
        for name in before:  # the file's own texture painted back unchanged: the same image at its own size
            assert images[name].shape == before[name].shape
            assert np.abs(images[name].astype(int) - before[name]).mean() < 2
        assert _texcoords(glb) == _texcoords(character.read_bytes())  # the file's UVs byte for byte
        gltf_clients.assert_valid(result.paths[0])
        seen = gltf_clients.blender_import(result.paths[0])
        gltf_clients.assert_blender_finds_the_test_character(seen, 64)
        assert seen["meshes"][skinned_asset.HEAD]["materials"][skinned_asset.FACE][1] == list(
            skinned_asset.FACE_IMAGE_SIZE)

    def test_each_material_gets_what_was_painted_in_its_tile(self, character, tmp_path):
        mesh = gloading.load_mesh(str(character))
        painted = torch.zeros(256, 256, 3)
        colours = {skinned_asset.MATERIAL: (0.0, 1.0, 0.0), skinned_asset.FACE: (1.0, 0.0, 0.0)}
        for tile in mesh.material_tiles:
            u0, v0, du, dv = tile.rect
            rows = slice(round((1 - v0 - dv) * 256), round((1 - v0) * 256))
            painted[rows, round(u0 * 256):round((u0 + du) * 256)] = torch.tensor(colours[tile.name])
        glb = open(gexport.export_mesh(mesh, painted, str(tmp_path), "p").paths[0], "rb").read()
        _, images = _images(glb)
        for name, colour in colours.items():
            assert np.abs(images[name].astype(int) - np.array(colour) * 255).max() <= 1, name

    def test_after_an_unwrap_they_share_one_atlas_with_the_rig(self, character, tmp_path):
        mesh, _ = guv.ensure_uvs(gloading.load_mesh(str(character)), "xatlas", guv.UnwrapOptions(texture_size=128))
        assert mesh.material_tiles == ()
        assert gexport.export_route(mesh) == gexport.route.REINDEX_THEN_WRITE_BACK
        path = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(tmp_path), "u").paths[0]
        doc, images = _images(open(path, "rb").read())
        assert all(image.shape == (32, 32, 3) for image in images.values())
        gltf_clients.assert_valid(path)
        gltf_clients.assert_blender_finds_the_test_character(gltf_clients.blender_import(path), 32)

    def test_draco_and_quantized_files_keep_their_tiles(self, character, tmp_path):
        for command in ("draco", "quantize"):
            encoded = gltf_clients.gltf_transform(command, character, tmp_path / f"{command}.glb")
            mesh = gloading.load_mesh(str(encoded))
            assert {t.name for t in mesh.material_tiles} == {skinned_asset.MATERIAL, skinned_asset.FACE}
            path = gexport.export_mesh(mesh, mesh.texture, str(tmp_path), command).paths[0]
            _, images = _images(open(path, "rb").read())
            assert images[skinned_asset.FACE].shape == (64, 96, 3)
            gltf_clients.assert_valid(path)

    def test_repeating_uvs_are_not_tiled(self, tmp_path):
        """A material whose texture repeats (UVs past 1) cannot share an atlas: the note says why."""
        from comfyui_genesistex.headless.testing import scene_files

        Image.fromarray(scene_files.quarter_image(), "RGB").save(tmp_path / "a.png")
        Image.fromarray(255 - scene_files.quarter_image(), "RGB").save(tmp_path / "b.png")
        (tmp_path / "m.mtl").write_text("newmtl red\nmap_Kd a.png\nnewmtl tiles\nmap_Kd b.png\n")
        (tmp_path / "r.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                                        "vt 0 0\nvt 4 0\nvt 4 4\nvt 0 4\nvt 0.5 0.5\n"
                                        "usemtl red\nf 1/5 2/5 3/5\nusemtl tiles\nf 1/1 3/3 4/4\n")
        mesh = gloading.load_mesh(str(tmp_path / "r.obj"))
        assert mesh.uvs is None and mesh.material_tiles == ()
        assert any("material 'tiles' has UVs outside [0, 1] (its texture repeats)" in note for note in mesh.notes)


@pytest.mark.parametrize("mode", ["keep", "textured"])
def test_a_part_without_uvs_beside_them(tmp_path, mode):
    """Body and head with their own textures and a visor without UVs: the textured parts keep their layouts as
    tiles (UV Unwrap charts the visor into the atlas's free space, or leaves it out in textured_only), and the
    export writes the one atlas, re-indexed, with the rig."""
    path = tmp_path / "visor.glb"
    path.write_bytes(skinned_asset.skinned_glb(visor=True, head=True))
    mesh = gloading.load_mesh(str(path))
    assert mesh.uvs is None and mesh.partial_uvs is not None
    laid, report = guv.ensure_uvs(mesh, mode)
    assert report.startswith("kept the file's own UVs"), report
    assert mesh.partial_uvs.texture is not None and laid.texture is not None
    out = gexport.export_mesh(laid, torch.rand(64, 64, 3), str(tmp_path), mode)
    gltf_clients.assert_valid(out.paths[0])
    seen = gltf_clients.blender_import(out.paths[0])
    gltf_clients.assert_blender_finds_the_test_character(seen, 64)
    assert seen["meshes"][skinned_asset.HEAD]["materials"][skinned_asset.FACE][1] == [64, 64]
