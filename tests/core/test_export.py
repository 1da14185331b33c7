import json
import os
import struct

import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import mesh as gmesh


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gmesh.load_mesh(mesh_path("fuze.obj"))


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
        back = gmesh.load_mesh(res.paths[0])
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

    def test_obj_mtl_png(self, fuze, tmp_path):
        res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "both", ("glb", "obj"))
        assert sorted(res.filenames) == ["both_00001_.glb", "both_00001_.mtl", "both_00001_.obj", "both_00001_.png"]
        obj = [p for p in res.paths if p.endswith(".obj")][0]
        back = gmesh.load_mesh(obj)
        assert back.texture is not None and back.texture.shape == fuze.texture.shape
        assert back.num_faces == fuze.num_faces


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

    def test_no_uvs(self, tmp_path):
        m = gmesh.mesh_from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
        with pytest.raises(gexport.ExportError, match="GTexUVUnwrap"):
            gexport.export_mesh(m, torch.zeros(4, 4, 3), str(tmp_path), "m")
