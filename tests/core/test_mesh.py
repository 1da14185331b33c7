import json
import logging

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core.loading import load as mesh_loading
from comfyui_genesistex.gtex_core.loading import textures as mesh_textures


class TestLoadFormats:
    def test_obj_with_mtl_texture(self, mesh_path):
        m = gloading.load_mesh(mesh_path("fuze.obj"))  # map_Kd file name has a space
        assert m.num_faces == 1000
        assert m.uvs is not None and m.uvs.shape == (m.num_vertices, 2)
        assert m.texture is not None and m.texture.shape == (1024, 1024, 3)
        assert 0.0 <= float(m.texture.min()) and float(m.texture.max()) <= 1.0

    def test_obj_mtl_without_texture(self, mesh_path):
        m = gloading.load_mesh(mesh_path("ico4uv.obj"))
        assert m.num_faces == 1280 and m.uvs is not None

    def test_obj_without_mtl_has_no_fake_texture(self, mesh_path):
        # trimesh invents a 2x2 placeholder image for OBJs without a material; it must not count as a texture
        m = gloading.load_mesh(mesh_path("spot.obj"))
        assert m.num_faces == 5856 and m.texture is None

    def test_ply(self, mesh_path):
        m = gloading.load_mesh(mesh_path("trimesh-bunny.ply"))
        assert m.num_faces == 16301 and m.uvs is None

    def test_stl(self, tmp_path):
        path = tmp_path / "box.stl"
        trimesh.creation.box(extents=(2.0, 4.0, 6.0)).export(path)
        m = gloading.load_mesh(str(path))
        assert m.num_faces == 12
        assert torch.allclose(m.original_vertices().abs().max(dim=0).values.float(),
                              torch.tensor([1.0, 2.0, 3.0]), atol=1e-5)

    def test_glb_applies_node_transform(self, mesh_path):
        m = gloading.load_mesh(mesh_path("Duck.glb"))
        extent = m.original_vertices().max(0).values - m.original_vertices().min(0).values
        # raw geometry is ~100 units across; the node's 0.01 scale makes it ~1.6
        assert 1.0 < float(extent.max()) < 3.0
        assert m.texture.shape == (512, 512, 3)  # palette PNG converted to RGB

    def test_scene_with_instances_and_transforms(self, tmp_path):
        scene = trimesh.Scene()
        box = trimesh.creation.box()
        move = trimesh.transformations.translation_matrix
        scene.add_geometry(box, node_name="a", geom_name="box", transform=move([5, 0, 0]))
        scene.add_geometry(box, node_name="b", geom_name="box", transform=move([-5, 0, 0]))
        scene.add_geometry(trimesh.creation.icosphere(1), node_name="c", geom_name="ball")
        path = tmp_path / "scene.glb"
        scene.export(path)
        m = gloading.load_mesh(str(path))
        assert m.num_faces == 12 + 12 + 80  # the box is instanced twice
        assert m.geometry_count == 3 and m.uvs is None
        ov = m.original_vertices()
        assert float(ov[:, 0].max()) == pytest.approx(5.5, abs=1e-5)
        assert float(ov[:, 0].min()) == pytest.approx(-5.5, abs=1e-5)


class TestNormalise:
    def test_unit_radius_and_centre(self, mesh_path):
        m = gloading.load_mesh(mesh_path("teapot.obj"))
        lo, hi = m.vertices.min(0).values, m.vertices.max(0).values
        assert torch.allclose((lo + hi) / 2, torch.zeros(3), atol=1e-6)
        assert float(m.vertices.norm(dim=1).max()) == pytest.approx(1.0, abs=1e-6)

    def test_original_units_round_trip(self, mesh_path):
        tm = trimesh.load(mesh_path("teapot.obj"))
        m = gloading.load_mesh(mesh_path("teapot.obj"))
        assert np.allclose(m.original_vertices().numpy(), tm.vertices, atol=1e-5)

    def test_normals_are_unit_and_outward(self):
        sphere = trimesh.creation.icosphere(3)
        m = gmesh.mesh_from_arrays(sphere.vertices, sphere.faces)
        n = m.vertex_normals
        assert torch.allclose(n.norm(dim=1), torch.ones(len(n)), atol=1e-5)
        assert float((n * m.vertices).sum(1).min()) > 0.99


class TestValidation:
    def test_missing_file(self, tmp_path):
        with pytest.raises(gmesh.MeshError, match="not found"):
            gloading.load_mesh(str(tmp_path / "nope.obj"))

    def test_unsupported_extension(self, tmp_path):
        p = tmp_path / "mesh.fbx"
        p.write_bytes(b"x")
        with pytest.raises(gmesh.MeshError, match="unsupported mesh format '.fbx'"):
            gloading.load_mesh(str(p))

    def test_unreadable_garbage(self, tmp_path):
        p = tmp_path / "broken.glb"
        p.write_bytes(b"not a glb at all")
        with pytest.raises(gmesh.MeshError, match="broken.glb"):
            gloading.load_mesh(str(p))

    def test_empty_file(self, tmp_path):
        p = tmp_path / "half_written.glb"
        p.write_bytes(b"")
        with pytest.raises(gmesh.MeshError, match="half_written.glb: the file is empty"):
            gloading.load_mesh(str(p))

    @pytest.mark.parametrize(("name", "content", "expected"), [
        ("mesh.glb", b"v 0 0 0\nf 1 1 1\n", "not a binary glTF file"),
        ("mesh.obj", b"glTF\x02\x00\x00\x00\x00\x00", "binary content in a text format"),
        ("mesh.gltf", b"solid cube\n", "not a glTF JSON file"),
    ])
    def test_content_that_is_not_the_extension(self, tmp_path, name, content, expected):
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(gmesh.MeshError, match=expected):
            gloading.load_mesh(str(p))

    def test_overflowing_coordinates_are_not_called_degenerate(self, tmp_path):
        p = tmp_path / "huge.obj"
        p.write_text("v 0 0 0\nv 1e200 0 0\nv 0 1e200 0\nf 1 2 3\n")
        with pytest.raises(gmesh.MeshError, match="coordinates reach 1e\\+200.*scale the mesh down"):
            gloading.load_mesh(str(p))

    def test_an_infinite_vertex_is_not_a_point_cloud(self, tmp_path):
        p = tmp_path / "inf.obj"
        p.write_text("v 0 0 0\nv 1 0 0\nv inf 1 0\nf 1 2 3\n")
        with pytest.raises(gmesh.MeshError, match="all 1 faces use NaN or infinite vertex"):
            gloading.load_mesh(str(p))

    def test_faces_on_a_nan_vertex_are_dropped_and_counted(self, tmp_path):
        p = tmp_path / "nan.obj"
        p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nv 1 1 1\nf 1 2 3\nf 2 4 3\nf 4 1 2\nf 2 5 3\n")
        m = gloading.load_mesh(str(p))
        assert m.faces.shape[0] == 2 and torch.isfinite(m.vertices).all()
        assert "dropped 2 faces on NaN/infinite vertices" in m.notes

    def test_each_note_is_logged_once(self, tmp_path, caplog):
        # a loader note (faces on a NaN vertex: a warning) and a scene note (how the parts were kept: info)
        scene = trimesh.Scene()
        box = trimesh.creation.box()
        box.vertices[0] = np.nan
        move = trimesh.transformations.translation_matrix
        scene.add_geometry(box, node_name="a", geom_name="box", transform=move([5, 0, 0]))
        scene.add_geometry(box, node_name="b", geom_name="box", transform=move([-5, 0, 0]))
        path = tmp_path / "twins.glb"
        scene.export(path)
        with caplog.at_level("INFO", logger="genesistex"):
            m = gloading.load_mesh(str(path))
        messages = [r.getMessage() for r in caplog.records]
        assert any("faces on NaN/infinite vertices" in n for n in m.notes)
        assert any(n.startswith("merged 2 objects") for n in m.notes)
        assert [messages.count(f"twins.glb: {n}") for n in m.notes] == [1] * len(m.notes)
        assert len(messages) == len(m.notes)

    def test_notes_are_worded_from_the_facts(self):
        facts = mesh_loading.LoadFacts(refused=["../a.png"], nan_faces=3, textures=[
            mesh_textures.TextureChange((9000, 100), (4500, 50)), mesh_textures.TextureChange((9000, 9000), None,
                                                                                            "OSError")])
        notes = mesh_loading.load_notes(facts)
        assert [level for level, _ in notes] == [logging.WARNING] * 4
        assert [text for _, text in notes] == [
            "did not read '../a.png': outside the mesh's folder (copy the files next to the mesh to use them)",
            "downscaled the file's 9000x100 texture to 4500x50 (GenesisTex reads textures up to 8192 per side)",
            "left out the file's 9000x9000 texture: it could not be read (OSError)",
            "dropped 3 faces on NaN/infinite vertices"]
        one_object = mesh_loading.Merge(1, 1, False, False, mesh_textures.NO_UVS)  # nothing to say
        assert mesh_loading.load_notes(mesh_loading.LoadFacts(merge=one_object)) == []

    def test_point_cloud(self, tmp_path):
        p = tmp_path / "cloud.ply"
        trimesh.PointCloud(np.random.rand(50, 3)).export(p)
        with pytest.raises(gmesh.MeshError, match="point cloud"):
            gloading.load_mesh(str(p))

    def test_empty_faces(self):
        with pytest.raises(gmesh.MeshError, match="no faces"):
            gmesh.mesh_from_arrays(np.random.rand(4, 3), np.zeros((0, 3), dtype=int))

    def test_nan_vertices(self):
        v = np.random.rand(4, 3)
        v[2, 1] = np.nan
        with pytest.raises(gmesh.MeshError, match=r"1 of 4 vertices are NaN or infinite \(first at index 2\)"):
            gmesh.mesh_from_arrays(v, [[0, 1, 2], [0, 2, 3]])

    def test_index_out_of_range(self):
        with pytest.raises(gmesh.MeshError, match=r"indices must lie in \[0, 2\]"):
            gmesh.mesh_from_arrays(np.random.rand(3, 3), [[0, 1, 3]])

    def test_quads_triangulated(self):
        v = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
        m = gmesh.mesh_from_arrays(v, [[0, 1, 2, 3]])
        assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
        assert any("triangulated 1 4-sided" in n for n in m.notes)

    def test_degenerate_dropped_with_count(self, caplog):
        v = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]]
        with caplog.at_level("INFO", logger="genesistex"):
            m = gmesh.mesh_from_arrays(v, [[0, 1, 2], [0, 0, 1], [0, 1, 3]])  # repeated index; collinear
        assert m.num_faces == 1
        assert "dropped 2 degenerate faces" in m.notes
        assert "dropped 2 degenerate faces" in caplog.text

    def test_all_degenerate(self):
        with pytest.raises(gmesh.MeshError, match="degenerate"):
            gmesh.mesh_from_arrays([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]])

    def test_million_faces_loads_and_renders(self):
        from comfyui_genesistex.gtex_core.render import cameras, raster

        sphere = trimesh.creation.icosphere(subdivisions=8)  # 1,310,720 faces
        m = gmesh.mesh_from_arrays(sphere.vertices, sphere.faces)
        assert m.num_faces == 1_310_720
        cam = cameras.make_camera_set([(0, 0)], 256, 256)[0]
        frags = raster.rasterize_view(m.vertices, m.faces, cam, 256, 256)
        area = float(frags.mask.float().mean())
        # the unit sphere framed exactly: its disc touches the border, area fraction pi/4
        assert area == pytest.approx(np.pi / 4, abs=0.01)

    def test_face_limit_message(self, monkeypatch):
        monkeypatch.setattr(gmesh.build, "MAX_FACES", 1)
        with pytest.raises(gmesh.MeshError, match="Decimate"):
            gmesh.mesh_from_arrays(np.random.rand(4, 3), [[0, 1, 2], [0, 2, 3]])


class TestContainment:
    """A mesh reads only files inside its own folder tree, whichever trimesh is installed (before 5, trimesh
    followed ``../`` and absolute paths: files from anywhere ended up in the GLB)."""

    @staticmethod
    def _secret(tmp_path):
        secret = tmp_path / "secret"
        secret.mkdir()
        Image.new("RGB", (8, 8), (255, 0, 0)).save(secret / "key.png")
        (secret / "other.mtl").write_text("newmtl m\nmap_Kd key.png\n")
        return secret

    _OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n"

    @pytest.mark.parametrize("how", ["relative", "absolute"])
    def test_mtl_outside_is_not_read(self, tmp_path, how):
        secret = self._secret(tmp_path)
        (tmp_path / "mesh").mkdir()
        ref = "../secret/other.mtl" if how == "relative" else str(secret / "other.mtl")
        p = tmp_path / "mesh" / "m.obj"
        p.write_text(f"mtllib {ref}\n" + self._OBJ)
        m = gloading.load_mesh(str(p))
        assert m.texture is None
        assert any("did not read" in n and "outside the mesh's folder" in n for n in m.notes)

    def test_texture_outside_is_not_read(self, tmp_path):
        secret = self._secret(tmp_path)
        (tmp_path / "mesh").mkdir()
        (tmp_path / "mesh" / "m.mtl").write_text(f"newmtl m\nmap_Kd {secret / 'key.png'}\n")
        p = tmp_path / "mesh" / "m.obj"
        p.write_text("mtllib m.mtl\n" + self._OBJ)
        m = gloading.load_mesh(str(p))
        assert m.texture is None  # a red texture from the secret folder before
        assert any("did not read" in n for n in m.notes)

    def test_texture_in_a_subfolder_is_read(self, tmp_path):
        (tmp_path / "mesh" / "tex").mkdir(parents=True)
        Image.new("RGB", (8, 8), (0, 255, 0)).save(tmp_path / "mesh" / "tex" / "ok.png")
        (tmp_path / "mesh" / "m.mtl").write_text("newmtl m\nmap_Kd tex/ok.png\n")
        p = tmp_path / "mesh" / "m.obj"
        p.write_text("mtllib m.mtl\n" + self._OBJ)
        m = gloading.load_mesh(str(p))
        assert m.texture is not None and float(m.texture[..., 1].mean()) > 0.9
        assert not any("did not read" in n for n in m.notes)

    def test_gltf_buffer_outside_is_a_clear_error(self, tmp_path):
        (tmp_path / "mesh").mkdir()
        for name, data in trimesh.creation.box().export(file_type="gltf").items():
            (tmp_path / ("mesh/" + name if name.endswith(".gltf") else name)).write_bytes(data)
        gltf = next((tmp_path / "mesh").glob("*.gltf"))
        doc = json.loads(gltf.read_text())
        for buffer in doc["buffers"]:
            buffer["uri"] = "../" + buffer["uri"]
        gltf.write_text(json.dumps(doc))
        with pytest.raises(gmesh.MeshError, match="outside the mesh's folder, which is not read"):
            gloading.load_mesh(str(gltf))


def _png(width, height, rows=None):
    """A grey RGB PNG of ``width`` x ``height`` streamed through zlib (no full image in memory); ``rows`` < height
    writes a truncated image (PIL reads the size from the header alone)."""
    import struct
    import zlib

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(1)
    row = b"\0" + b"\x80" * (3 * width)
    data = b"".join(comp.compress(row) for _ in range(height if rows is None else rows)) + comp.flush()
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", data) + chunk(b"IEND", b""))


def _glb_with_png(path, png):
    """A textured box GLB whose base-colour image is ``png`` (bytes)."""
    import struct

    box = trimesh.creation.box()
    box.visual = trimesh.visual.TextureVisuals(
        uv=np.random.default_rng(0).random((len(box.vertices), 2)),
        material=trimesh.visual.material.PBRMaterial(baseColorTexture=Image.new("RGB", (4, 4), (9, 9, 9))))
    glb = box.export(file_type="glb")
    jlen = struct.unpack("<I", glb[12:16])[0]
    doc = json.loads(glb[20:20 + jlen])
    blen = struct.unpack("<I", glb[20 + jlen:24 + jlen])[0]
    binary = bytearray(glb[28 + jlen:28 + jlen + blen])
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    view["byteOffset"], view["byteLength"] = len(binary), len(png)
    binary += png + b"\0" * (-len(png) % 4)
    doc["buffers"][0]["byteLength"] = len(binary)
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    body = struct.pack("<I", len(js)) + b"JSON" + js + struct.pack("<I", len(binary)) + b"BIN\0" + bytes(binary)
    path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
    return path


class TestFileTextureLimits:
    def test_a_texture_larger_than_the_limit_is_downscaled_with_a_note(self, tmp_path, monkeypatch):
        monkeypatch.setattr(mesh_textures, "MAX_TEXTURE_SIDE", 64)
        mesh = gloading.load_mesh(str(_glb_with_png(tmp_path / "big.glb", _png(300, 200))))
        assert tuple(mesh.texture.shape) == (40, 60, 3)  # a whole factor (5) on both sides
        assert torch.allclose(mesh.texture, torch.full_like(mesh.texture, 128 / 255))
        assert any("downscaled the file's 300x200 texture to 60x40" in n for n in mesh.notes)

    def test_a_texture_within_the_limit_is_kept(self, tmp_path):
        mesh = gloading.load_mesh(str(_glb_with_png(tmp_path / "ok.glb", _png(300, 200))))
        assert tuple(mesh.texture.shape) == (200, 300, 3)
        assert not [n for n in mesh.notes if "texture" in n and "writes the painted texture back" not in n]

    def test_a_glb_with_a_huge_png_needs_at_most_twice_its_decoded_image(self, tmp_path):
        """A few hundred KB of GLB holding a 13000² PNG: loading and writing it back peak below twice the decoded
        image (a 12000² one peaked at 4.4 GB when read as float32 at full size, and at 2.5x its decoded size while
        the float copy was made through temporaries). Measured in a process of its own: what earlier tests left
        in this one's heap would blur the figure."""
        import subprocess
        import sys

        path = _glb_with_png(tmp_path / "bomb.glb", _png(13000, 13000))
        assert path.stat().st_size < 3_000_000
        script = (
            "import sys, torch\n"
            "from pathlib import Path\n"
            "from comfyui_genesistex.gtex_core import export, loading\n"
            "def kb(f): return int(next(l for l in Path('/proc/self/status').read_text().splitlines()"
            " if l.startswith(f + ':')).split()[1])\n"
            "Path('/proc/self/clear_refs').write_text('5')\n"
            "before = kb('VmRSS')\n"
            "mesh = loading.load_mesh(sys.argv[1])\n"
            "export.export_mesh(mesh, torch.rand(256, 256, 3), sys.argv[2], 'back')\n"
            "print(tuple(mesh.texture.shape), (kb('VmHWM') - before) * 1024)\n")
        proc = subprocess.run([sys.executable, "-c", script, str(path), str(tmp_path)], capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        shape, peak = proc.stdout.strip().rsplit(" ", 1)
        decoded = 13000 * 13000 * 3
        assert shape == "(6500, 6500, 3)"
        assert int(peak) < 2.0 * decoded, f"loading and export peaked at {int(peak) / decoded:.2f}x the decoded image"

    def test_an_image_too_large_to_open_is_noted(self, tmp_path):
        # 20000² is past PIL's decompression-bomb limit: trimesh drops it without a word
        mesh = gloading.load_mesh(str(_glb_with_png(tmp_path / "huge.glb", _png(20000, 20000, rows=1))))
        assert mesh.texture is None
        assert any("base-colour image (1 in all) could not be read" in n for n in mesh.notes)
