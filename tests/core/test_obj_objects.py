"""An OBJ's objects and groups (``o`` / ``g``): read per face, kept as the scene's objects through load, export
(GLB and OBJ) and a reload; files that name one object stay one object."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.loading import obj_objects
from comfyui_genesistex.headless.testing import scene_files

SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


class TestScanStates:
    def test_states_persist_and_an_object_does_not_reset_the_group(self):
        text = SQUARE + "g left\nf 1 2 3\no B\nf 1 3 4\ng right\nusemtl red\nf 2 3 4\n"
        states = obj_objects.scan_states(text)
        assert list(states) == [(None, None, "left"), (None, "B", "left"), ("red", "B", "right")]
        assert states[(None, "B", "left")][0].tolist() == [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
        assert states[("red", "B", "right")][1] == 1 and obj_objects.scan_states(SQUARE + "f 1 2 3 4\n")[
            (None, None, None)][1] == 2  # triangles: a quad makes two

    def test_relative_indices_and_texture_indices(self):
        text = SQUARE + "vt 0 0\no A\nf -4/1 -3/1 -2/1\n"
        assert obj_objects.scan_states(text)[(None, "A", None)][0].tolist() == [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0],
                                                                            [1.0, 1.0, 0.0]]

    def test_only_files_naming_several_parts_are_split(self):
        assert not obj_objects.names_several_parts(SQUARE + "o only\nf 1 2 3\n")
        assert not obj_objects.names_several_parts(SQUARE + "o same\nf 1 2 3\no same\nf 1 3 4\n")
        assert obj_objects.names_several_parts(SQUARE + "o A\nf 1 2 3\ng lid\nf 1 3 4\n")

    def test_a_geometry_no_state_explains_is_not_matched(self):
        text = SQUARE + "o A\nf 1 2 3\no B\nf 1 3 4\n"
        wrong = trimesh.Trimesh([[0, 0, 0], [5, 0, 0], [0, 5, 0]], [[0, 1, 2]], process=False)
        assert obj_objects.match_geometries({"x": wrong}, text) is None


@pytest.fixture
def crates(tmp_path):
    return tmp_path / scene_files.objects_obj(tmp_path)


def _nodes(mesh) -> list[tuple[str, str, int]]:
    return [(n.name, n.parent, int((mesh.scene.face_part == n.part).sum())) for n in mesh.scene.nodes]


class TestObjectsKept:
    def test_objects_and_a_group_become_the_scene(self, crates):
        mesh = gloading.load_mesh(str(crates))
        text = crates.read_text()
        lines = text.split("\n")
        lid = lines.index("g Lid")
        barrel = lines.index("o Barrel")
        n_crate = barrel - lines.index("o Crate") - 1
        assert _nodes(mesh) == [("Crate", "", n_crate), ("Barrel", "", lid - barrel - 1),
                                ("Lid", "Barrel", len(lines) - 1 - lid - 1)]
        # one texture for all of them: the file's UVs and image kept, valid for baking
        assert mesh.uvs is not None and mesh.texture is not None
        assert guv.check_existing_uvs(mesh).valid

    def test_the_glb_gives_back_the_objects(self, crates):
        mesh = gloading.load_mesh(str(crates))
        tree = scene_files.glb_json(gexport.glb_bytes(mesh, mesh.texture))
        nodes = {n["name"]: n for n in tree["nodes"]}
        assert set(nodes) == {"Crate", "Barrel", "Lid"}
        assert [tree["nodes"][k]["name"] for k in nodes["Barrel"].get("children", [])] == ["Lid"]
        out = trimesh.load(trimesh.util.wrap_as_stream(gexport.glb_bytes(mesh, mesh.texture)), file_type="glb",
                           force="scene")
        assert np.allclose(out.bounds, trimesh.load(str(crates), force="scene").bounds, atol=1e-5)

    def test_the_obj_export_reloads_as_the_same_objects(self, crates, tmp_path):
        mesh = gloading.load_mesh(str(crates))
        payloads = gexport.obj_payloads(mesh, mesh.texture, "again")
        out = tmp_path / "out"
        out.mkdir()
        for ext, data in payloads.items():
            (out / f"again.{ext}").write_bytes(data)
        again = gloading.load_mesh(str(out / "again.obj"))
        # OBJ has no hierarchy: the group comes back as an object of its own, with its faces
        assert [(name, count) for name, _, count in _nodes(again)] == [(n, c) for n, _, c in _nodes(mesh)]
        assert torch.allclose(again.original_vertices().min(0).values, mesh.original_vertices().min(0).values,
                              atol=1e-6)

    def test_an_unmatched_split_keeps_one_object(self, crates, monkeypatch):
        monkeypatch.setattr(obj_objects, "match_geometries", lambda geometries, text, states=None: None)
        mesh = gloading.load_mesh(str(crates))
        assert mesh.scene is None and mesh.num_faces == gloading.load_mesh(str(crates)).num_faces
        assert any("could not be told apart" in note for note in mesh.notes)


class TestOneObject:
    def _two_materials(self, tmp_path, same_image: bool):
        Image.fromarray(scene_files.quarter_image(), "RGB").save(tmp_path / "a.png")
        Image.fromarray(255 - scene_files.quarter_image(), "RGB").save(tmp_path / "b.png")
        second = "a.png" if same_image else "b.png"
        (tmp_path / "m.mtl").write_text(f"newmtl red\nmap_Kd a.png\nnewmtl blue\nmap_Kd {second}\n")
        (tmp_path / "one.obj").write_text("mtllib m.mtl\n" + SQUARE + "vt 0 0\nvt 0.5 0\nvt 0.5 0.5\nvt 0 0.5\n"
                                          "o Sign\nusemtl red\nf 1/1 2/2 3/3\nusemtl blue\nf 1/1 3/3 4/4\n")
        return gloading.load_mesh(str(tmp_path / "one.obj"))

    def test_one_object_in_two_materials_sharing_an_image(self, tmp_path):
        mesh = self._two_materials(tmp_path, same_image=True)
        assert mesh.scene is None and mesh.num_faces == 2
        assert mesh.uvs is not None and mesh.texture is not None and guv.check_existing_uvs(mesh).valid

    def test_two_images_are_two_tiles_of_one_atlas(self, tmp_path):
        """Each material's image keeps its own UV space: laid side by side in the working atlas, which holds both
        images (the red one's UV (0.25, 0.25) shows the red image's texel there)."""
        mesh = self._two_materials(tmp_path, same_image=False)
        assert mesh.scene is None and mesh.uvs is not None and guv.check_existing_uvs(mesh).valid
        assert sorted(t.name for t in mesh.material_tiles) == ["blue", "red"]
        assert all(t.size == (128, 128) and t.materials == () for t in mesh.material_tiles)
        red, blue = (next(t for t in mesh.material_tiles if t.name == n) for n in ("red", "blue"))
        assert max(red.rect[0], blue.rect[0]) >= min(red.rect[0], blue.rect[0]) + red.rect[2]  # side by side
        side = mesh.texture.shape[0]
        for tile, image in ((red, scene_files.quarter_image()), (blue, 255 - scene_files.quarter_image())):
            u, v = tile.rect[0] + 0.3 * tile.rect[2], tile.rect[1] + 0.3 * tile.rect[3]
            got = mesh.texture[int((1 - v) * side), int(u * side)].numpy() * 255
            assert np.abs(got - image[int(0.7 * 128), int(0.3 * 128)]).max() < 3
        assert any("2 materials, each with its own texture" in note for note in mesh.notes)

    def test_the_obj_export_keeps_the_material_names(self, tmp_path):
        mesh = self._two_materials(tmp_path, same_image=True)

        def corners(m) -> dict[str, set]:  # material -> the corners of its triangle, in the file's units
            v = m.original_vertices()
            return {m.materials.names[int(k)]: {tuple(round(float(x), 6) for x in v[i]) for i in face.tolist()}
                    for face, k in zip(m.faces, m.materials.face_material)}

        assert corners(mesh) == {"red": {(0, 0, 0), (1, 0, 0), (1, 1, 0)}, "blue": {(0, 0, 0), (1, 1, 0), (0, 1, 0)}}
        payloads = gexport.obj_payloads(mesh, mesh.texture, "again")
        obj = payloads["obj"].decode().splitlines()
        assert [line.split()[0] for line in obj if line.startswith(("usemtl", "f "))] == ["usemtl", "f"] * 2
        mtl = payloads["mtl"].decode().splitlines()
        assert sorted(line for line in mtl if line.startswith("newmtl")) == ["newmtl blue", "newmtl red"]
        assert [line for line in mtl if line.startswith("map_Kd")] == ["map_Kd again.png"] * 2  # the painted one
        out = tmp_path / "out"
        out.mkdir()
        for ext, data in payloads.items():
            (out / f"again.{ext}").write_bytes(data)
        again = gloading.load_mesh(str(out / "again.obj"))
        assert corners(again) == corners(mesh) and again.texture is not None

    def test_invented_material_names_are_not_the_files(self, mesh_path):
        # spot.obj names no material (trimesh calls its own "material_0"): the export names its one material
        mesh = gloading.load_mesh(str(mesh_path("spot.obj")))
        assert mesh.materials is None
        assert "usemtl genesistex" in gexport.obj_payloads(mesh, torch.rand(8, 8, 3), "s")["obj"].decode()

    def test_material_names_survive_an_unwrap_per_face(self, crates):
        mesh = gloading.load_mesh(str(crates))
        laid = guv.xatlas_unwrap(mesh, guv.UnwrapOptions(texture_size=128))
        assert laid.materials.names == ("wood",) and len(laid.materials.face_material) == laid.num_faces
        obj = gexport.obj_payloads(laid, torch.rand(8, 8, 3), "c")["obj"].decode().splitlines()
        assert [line for line in obj if line.startswith(("o ", "usemtl"))] == [
            "o Crate", "usemtl wood", "o Barrel", "usemtl wood", "o Lid", "usemtl wood"]

    def test_groups_alone_are_objects_at_the_root(self, tmp_path):
        (tmp_path / "g.obj").write_text(SQUARE + "g top\nf 1 2 3\ng bottom\nf 1 3 4\n")
        mesh = gloading.load_mesh(str(tmp_path / "g.obj"))
        assert _nodes(mesh) == [("top", "", 1), ("bottom", "", 1)]


CUBE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\n"


class TestMatching:
    def test_groups_on_one_vertex_pool_are_told_apart_by_their_faces(self, tmp_path):
        # both groups use all 8 corners: the triangle counts (2 quads vs 4 quads) tell them apart
        (tmp_path / "cube.obj").write_text(CUBE + "g caps\nf 1 4 3 2\nf 5 6 7 8\n"
                                           "g sides\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n")
        mesh = gloading.load_mesh(str(tmp_path / "cube.obj"))
        assert _nodes(mesh) == [("caps", "", 4), ("sides", "", 8)]

    def test_states_alike_in_positions_and_size_keep_one_object(self, tmp_path):
        (tmp_path / "twin.obj").write_text(SQUARE + "g a\nf 1 2 3 4\ng b\nf 1 3 2 4\n")
        mesh = gloading.load_mesh(str(tmp_path / "twin.obj"))
        assert mesh.scene is None and mesh.num_faces == 4
        assert any("could not be told apart" in note for note in mesh.notes)

    def test_faces_before_any_name_are_named_after_the_file(self, tmp_path):
        # an "o" without a name sets nothing (as trimesh reads it)
        (tmp_path / "plain.obj").write_text(SQUARE + "o \nf 1 2 3\ng lid\nf 1 3 4\ng top\nf 2 3 4\n")
        mesh = gloading.load_mesh(str(tmp_path / "plain.obj"))
        assert [n.name for n in mesh.scene.nodes] == ["plain", "lid", "top"]
