import json
import os
import struct
from pathlib import Path

import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core.render import cameras as gcam


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gloading.load_mesh(mesh_path("fuze.obj"))


def read_glb_texcoords(path):
    """TEXCOORD_0 straight from the GLB's JSON + binary chunk (no trimesh), as stored (glTF v-down)."""
    data = open(path, "rb").read()
    json_len = struct.unpack_from("<I", data, 12)[0]
    gltf = json.loads(data[20:20 + json_len])
    bin_start = 20 + json_len + 8
    prim = gltf["meshes"][0]["primitives"][0]
    acc = gltf["accessors"][prim["attributes"]["TEXCOORD_0"]]
    view = gltf["bufferViews"][acc["bufferView"]]
    off = bin_start + view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(data, dtype="<f4", count=acc["count"] * 2, offset=off).reshape(-1, 2)


class TestGLB:
    def test_round_trip(self, fuze, tmp_path):
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "GenesisTex/fuze")
        assert res.relative == ("GenesisTex/fuze_00001_.glb",)
        back = gloading.load_mesh(res.paths[0])
        assert torch.allclose(back.uvs, fuze.uvs, atol=1e-6)
        expected = (fuze.texture.numpy() * 255 + 0.5).astype(np.uint8)
        assert np.array_equal((back.texture.numpy() * 255 + 0.5).astype(np.uint8), expected)
        assert torch.allclose(back.original_vertices(), fuze.original_vertices(), atol=1e-5)  # user's units

    def test_v_flipped_only_at_the_boundary(self, fuze, tmp_path):
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "x")
        stored = read_glb_texcoords(res.paths[0])
        assert np.allclose(stored[:, 0], fuze.uvs[:, 0].numpy(), atol=1e-6)
        assert np.allclose(stored[:, 1], 1.0 - fuze.uvs[:, 1].numpy(), atol=1e-6)

    def test_never_overwrites(self, fuze, tmp_path):
        a = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "m")
        before = open(a.paths[0], "rb").read()
        b = gexport.export_mesh(fuze, torch.zeros(16, 16, 3), str(tmp_path), "m")
        assert a.paths[0] != b.paths[0] and b.filenames[0] == "m_00002_.glb"
        assert open(a.paths[0], "rb").read() == before
        assert not [f for f in os.listdir(tmp_path) if f.endswith(".part")]  # no temp files left

    @pytest.mark.parametrize("umask", [0o022, 0o077])
    def test_files_follow_the_umask(self, fuze, tmp_path, umask):
        old = os.umask(umask)
        try:
            res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "m", ("glb", "obj"))
        finally:
            os.umask(old)
        for path in res.paths:
            assert os.stat(path).st_mode & 0o777 == 0o666 & ~umask, path

    def test_obj_mtl_png(self, fuze, tmp_path):
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "both", ("glb", "obj"))
        assert sorted(res.filenames) == ["both_00001_.glb", "both_00001_.mtl", "both_00001_.obj", "both_00001_.png"]
        obj = [p for p in res.paths if p.endswith(".obj")][0]
        back = gloading.load_mesh(obj)
        assert back.texture is not None and back.texture.shape == fuze.texture.shape
        assert back.num_faces == fuze.num_faces


class TestObjNames:
    """The OBJ's MTL and PNG are named so that every reader takes the name the export wrote: `map_Kd my mesh -x`
    reads as the option -x in readers that split at whitespace, so the file was not staged or uploaded."""

    @pytest.mark.parametrize(("prefix", "stem"), [("my mesh -x", "my_mesh_-x"), ("d/-lead  two", "_-lead__two")])
    def test_a_name_with_spaces_and_dashes_reads_back(self, fuze, tmp_path, prefix, stem):
        import trimesh

        from comfyui_genesistex.gtex_core.loading import files as mesh_files

        name = prefix.split("/")[-1]
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), prefix, ("glb", "obj"))
        assert [os.path.basename(p) for p in res.paths] == [f"{name}_00001_.glb", f"{name}_00001_.obj",
                                                             f"{stem}_00001_.mtl", f"{stem}_00001_.png"]
        obj, mtl, png = (Path(p) for p in res.paths[1:])
        assert f"mtllib {stem}_00001_.mtl" in obj.read_text().splitlines()
        map_kd = [line for line in mtl.read_text().splitlines() if line.startswith("map_Kd")]
        assert map_kd == [f"map_Kd {stem}_00001_.png"]
        args = map_kd[0].split()[1:]
        assert len(args) == 1 and not args[0].startswith("-")  # one token, not an option
        loaded = trimesh.load(str(obj), force="mesh")
        assert loaded.visual.material.image is not None
        assert loaded.visual.material.image.size == (fuze.texture.shape[1], fuze.texture.shape[0])
        assert gloading.load_mesh(str(obj)).texture is not None
        assert mesh_files.companion_files(obj) == ([mtl.resolve(), png.resolve()], [])

    def test_the_counter_is_free_for_both_names(self, fuze, tmp_path):
        (tmp_path / "my_mesh_00001_.png").write_bytes(b"another export's texture")
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "my mesh", ("glb", "obj"))
        assert res.filenames == ("my mesh_00002_.glb", "my mesh_00002_.obj", "my_mesh_00002_.mtl",
                                 "my_mesh_00002_.png")
        assert (tmp_path / "my_mesh_00001_.png").read_bytes() == b"another export's texture"


class TestPrefix:
    @pytest.mark.parametrize("prefix", ["../evil", "a/../../b", "/tmp/abs", "C:/x", "~/x", "", "  ", "a/.."])
    def test_refused(self, prefix, fuze, tmp_path):
        with pytest.raises(gexport.ExportError) as e:
            gexport.export_mesh(fuze, fuze.texture, str(tmp_path / "out"), prefix)
        assert "filename_prefix" in str(e.value)
        assert not (tmp_path / "evil").exists() and not os.path.exists("/tmp/abs_00001_.glb")

    def test_symlink_escape_refused(self, fuze, tmp_path):
        out = tmp_path / "out"
        out.mkdir()
        (tmp_path / "elsewhere").mkdir()
        os.symlink(tmp_path / "elsewhere", out / "link")
        with pytest.raises(gexport.ExportError, match="outside the output folder"):
            gexport.export_mesh(fuze, fuze.texture, str(out), "link/m")
        assert os.listdir(tmp_path / "elsewhere") == []

    def test_subfolders_created(self, fuze, tmp_path):
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "a/b/c")
        assert res.subfolder == "a/b" and os.path.isfile(res.paths[0])

    def test_a_path_too_long_is_refused_at_validation_and_creates_nothing(self, fuze, tmp_path, monkeypatch):
        from comfyui_genesistex.nodes import _host, export_nodes

        out = tmp_path / "out"
        out.mkdir()
        monkeypatch.setattr(_host, "output_directory", lambda: str(out))
        prefix = "/".join(["d" * 250] * 20) + "/mesh"  # every name fits, the path does not
        # used to pass validation, then fail after the whole pipeline with a raw OSError, leaving empty folders
        message = export_nodes.GTexExportGLB.VALIDATE_INPUTS(prefix)
        assert isinstance(message, str) and message.startswith(f"filename_prefix is {len(prefix)} bytes long")
        assert "at most 4095 bytes per path" in message and str(out) in message
        assert export_nodes.GTexExportGLB.VALIDATE_INPUTS("GenesisTex/mesh") is True
        with pytest.raises(gexport.ExportError, match="bytes per path"):
            gexport.export_mesh(fuze, fuze.texture, str(out), prefix, ("glb", "obj"))
        with pytest.raises(gexport.ExportError, match="bytes per path"):
            export_nodes.GTexExportGLB().export(fuze, fuze.texture[None], prefix, False, True)
        assert list(out.iterdir()) == []

    def test_no_uvs(self, tmp_path):
        m = gmesh.mesh_from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        with pytest.raises(gmesh.MissingUVsError, match=r"no UVs, which export needs.*uv\.unwrap"):
            gexport.export_mesh(m, torch.zeros(4, 4, 3), str(tmp_path), "m")
        assert os.listdir(tmp_path) == []


class TestSidecar:
    CAMS = (("sampling", gcam.make_camera_set(gcam.PAPER_SAMPLING, 256, 256, name="sampling")),
            ("inpainting", gcam.make_camera_set([(20, 10), (-30, 300)], 128, 192, "perspective", 50.0, 4.0, 1.1,
                                                "mine")))

    def test_written_beside_the_glb_and_read_back(self, fuze, tmp_path):
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "s/m", sidecar=gexport.sidecar_data((32, 32),
                                                                                                       self.CAMS))
        assert res.relative == ("s/m_00001_.glb", "s/m_00001_.genesistex.json")
        side = gexport.sidecar_path(res.paths[0])
        assert str(side) == res.paths[1]
        data = json.loads(side.read_text())
        assert data["format"] == "genesistex-export" and data["version"] == 1 and data["texture_size"] == [32, 32]
        assert [r["stage"] for r in data["painting_cameras"]] == ["sampling", "inpainting"]
        back = gexport.read_sidecar(res.paths[0])
        assert back.texture_size == (32, 32)
        for (stage, cams), (stage2, cams2) in zip(self.CAMS, back.painting_cameras):
            assert stage == stage2 and cams2.cameras == cams.cameras and cams2.settings == cams.settings
            assert (cams2.name, cams2.width, cams2.height) == (cams.name, cams.width, cams.height)

    def test_never_overwrites_and_shares_the_counter(self, fuze, tmp_path):
        (tmp_path / "m_00001_.genesistex.json").write_text("{}")  # a leftover sidecar claims counter 1
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "m", ("glb", "obj"),
                                  sidecar=gexport.sidecar_data((8, 8)))
        assert sorted(res.filenames) == ["m_00002_.genesistex.json", "m_00002_.glb", "m_00002_.mtl",
                                         "m_00002_.obj", "m_00002_.png"]
        assert res.filenames[0] == "m_00002_.glb"
        assert (tmp_path / "m_00001_.genesistex.json").read_text() == "{}"

    def test_missing_and_unreadable(self, fuze, tmp_path):
        plain = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "p")
        assert len(plain.paths) == 1 and gexport.read_sidecar(plain.paths[0]) is None
        gexport.sidecar_path(plain.paths[0]).write_text('{"format": "something else"}')
        with pytest.raises(gexport.ExportError, match="not a GenesisTex export sidecar"):
            gexport.read_sidecar(plain.paths[0])
        with pytest.raises(gexport.ExportError, match="add 'glb'"):
            gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "o", ("obj",), sidecar=gexport.sidecar_data((8, 8)))


class TestExportNode:
    """GTexExportGLB outside ComfyUI: it finds the painting cameras upstream of itself in the API prompt."""

    PROMPT = {
        "cams": {"class_type": "GTexCameraSet", "inputs": {
            "preset": "paper_sampling", "elevations": "0", "azimuths": "0", "projection": "perspective",
            "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1, "width": 256, "height": 256}},
        "icams": {"class_type": "GTexCameraSet", "inputs": {
            "preset": "custom", "elevations": "30", "azimuths": "0, 120, 240",
            "projection": "orthographic", "fov": 40.0, "distance": 0.0, "ortho_scale": 1.2, "width": 128,
            "height": 128}},
        "sampler": {"class_type": "GTexTextureSpaceSampler", "inputs": {"cameras": ["cams", 0]}},
        "inpaint": {"class_type": "GTexRefInpaint", "inputs": {"cameras": ["icams", 0], "texture": ["sampler", 0]}},
        "export": {"class_type": "GTexExportGLB", "inputs": {"texture": ["inpaint", 0]}},
        "other": {"class_type": "GTexTextureSpaceSampler", "inputs": {"cameras": ["icams", 0]}},  # not upstream
    }

    def test_sidecar_records_the_upstream_cameras(self, fuze, tmp_path, monkeypatch):
        from comfyui_genesistex.nodes import _host, export_nodes

        monkeypatch.setattr(_host, "output_directory", lambda: str(tmp_path))
        out = export_nodes.GTexExportGLB().export(fuze, fuze.texture[None], "n/m", False, False,
                                                  prompt=self.PROMPT, unique_id="export")
        assert out["result"][0] == "n/m_00001_.glb" and out["result"][1].startswith("a GLB built from the mesh")
        assert out["ui"]["text"] == [out["result"][1]]
        side = gexport.read_sidecar(tmp_path / "n" / "m_00001_.glb")
        assert [(s, c.views, c.width) for s, c in side.painting_cameras] == [
            ("sampling", gcam.PAPER_SAMPLING, 256), ("inpainting", ((30, 0), (30, 120), (30, 240)), 128)]
        assert side.painting_cameras[1][1].settings.ortho_half_height == 1.2
        # without a prompt (or cameras it cannot tell for sure) the sidecar records none
        export_nodes.GTexExportGLB().export(fuze, fuze.texture[None], "n/m", False, False)
        assert gexport.read_sidecar(tmp_path / "n" / "m_00002_.glb").painting_cameras == ()
        linked = {**self.PROMPT, "cams": {**self.PROMPT["cams"], "inputs": {**self.PROMPT["cams"]["inputs"],
                                                                           "width": ["int", 0]}}}
        assert export_nodes.painting_cameras(linked, "export") == []

    def test_provenance_in_the_glb_reads_back(self, fuze, tmp_path, monkeypatch):
        from comfyui_genesistex.nodes import _host, export_nodes

        monkeypatch.setattr(_host, "output_directory", lambda: str(tmp_path))
        workflow = {"nodes": [{"id": 1, "type": "GTexExportGLB"}], "links": []}
        node = export_nodes.GTexExportGLB()
        node.export(fuze, fuze.texture[None], "p/m", False, False, True, prompt=self.PROMPT,
                    extra_pnginfo={"workflow": workflow}, unique_id="export")
        meta = gexport.read_glb_metadata(str(tmp_path / "p" / "m_00001_.glb"))
        assert json.loads(meta["prompt"]) == self.PROMPT and json.loads(meta["workflow"]) == workflow
        # the option leaves it out; the mesh and texture are the same either way
        node.export(fuze, fuze.texture[None], "p/m", False, False, False, prompt=self.PROMPT,
                    extra_pnginfo={"workflow": workflow}, unique_id="export")
        assert gexport.read_glb_metadata(str(tmp_path / "p" / "m_00002_.glb")) == {}
        a, b = (gloading.load_mesh(str(tmp_path / "p" / f"m_0000{k}_.glb")) for k in (1, 2))
        assert torch.equal(a.vertices, b.vertices) and torch.equal(a.texture, b.texture)

    def test_host_disable_metadata_wins(self, fuze, tmp_path, monkeypatch):
        from comfyui_genesistex.nodes import _host, export_nodes

        monkeypatch.setattr(_host, "output_directory", lambda: str(tmp_path))
        monkeypatch.setattr(_host, "metadata_disabled", lambda: True)
        export_nodes.GTexExportGLB().export(fuze, fuze.texture[None], "q/m", False, False, True,
                                            prompt=self.PROMPT, unique_id="export")
        assert gexport.read_glb_metadata(str(tmp_path / "q" / "m_00001_.glb")) == {}

    def test_not_a_glb(self, tmp_path):
        (tmp_path / "x.glb").write_bytes(b"not a glb at all, just text")
        with pytest.raises(gexport.ExportError, match="is not a GLB file"):
            gexport.read_glb_metadata(str(tmp_path / "x.glb"))
