
import pytest
import torch
import trimesh

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv


class TestKeepExisting:
    def test_valid_uvs_kept(self, mesh_path):
        for name in ("fuze.obj", "ico4uv.obj"):
            m = gloading.load_mesh(mesh_path(name))
            out, report = guv.ensure_uvs(m, "keep")
            assert out is m and "kept" in report

    def test_uvs_outside_unit_square_not_kept(self, mesh_path):
        m = gloading.load_mesh(mesh_path("BoxTextured.glb"))  # u in [0, 6] (REPEAT)
        check = guv.check_existing_uvs(m)
        assert not check.valid and "leave [0, 1]" in check.reason and "u in [0, 6]" in check.reason
        out, report = guv.ensure_uvs(m, "keep")
        assert "leave [0, 1]" in report
        assert float(out.uvs.min()) >= 0 and float(out.uvs.max()) <= 1

    def test_overlapping_charts_not_kept(self, mesh_path):
        m = gloading.load_mesh(mesh_path("Duck.glb"))  # mirrored halves share texture space
        check = guv.check_existing_uvs(m)
        assert not check.valid and "overlap" in check.reason and check.overlap_fraction > 0.5

    def test_several_geometries_not_kept(self):
        a = trimesh.creation.box()
        m = gmesh.mesh_from_arrays(a.vertices, a.faces, uvs=torch.rand(8, 2), geometry_count=2)
        assert "2 geometries" in guv.check_existing_uvs(m).reason

    def test_no_uvs(self, mesh_path):
        assert guv.check_existing_uvs(gloading.load_mesh(mesh_path("teapot.obj"))).reason == "the mesh has no UVs"


class TestXatlas:
    def test_unwrap_is_valid_for_baking(self, mesh_path):
        m = gloading.load_mesh(mesh_path("teapot.obj"))
        out = guv.xatlas_unwrap(m, guv.UnwrapOptions(texture_size=512, padding=2))
        assert out.uvs.shape == (out.num_vertices, 2) and out.num_faces == m.num_faces
        check = guv.check_existing_uvs(out, resolution=512)
        assert check.valid, check.reason
        # the split vertices are the same surface points
        assert torch.allclose(out.vertices[out.faces].mean(1).sum(0), m.vertices[m.faces].mean(1).sum(0), atol=1e-2)
        assert m.uvs is None  # input untouched

    def test_cache_by_geometry(self, mesh_path, monkeypatch):
        import xatlas

        opts = guv.UnwrapOptions(texture_size=256, padding=1)
        m1 = gloading.load_mesh(mesh_path("trimesh-bunny.ply"))
        first = guv.xatlas_unwrap(m1, opts)
        m2 = gloading.load_mesh(mesh_path("trimesh-bunny.ply"))  # a new object, same geometry

        def no_second_unwrap(*args, **kwargs):
            raise AssertionError("xatlas ran again for a geometry it had unwrapped")

        # what holds at any machine speed: the second unwrap is the cache's, xatlas is not asked again
        monkeypatch.setattr(xatlas, "Atlas", no_second_unwrap)
        out = guv.xatlas_unwrap(m2, opts)
        assert out.uvs is not None and torch.equal(out.uvs, first.uvs)

    def test_padding_scales_with_resolution(self, mesh_path, monkeypatch):
        import xatlas

        seen = {}
        real = xatlas.PackOptions

        class Spy(real):
            def __setattr__(self, k, v):
                seen[k] = v
                super().__setattr__(k, v)

        monkeypatch.setattr(xatlas, "PackOptions", Spy)
        m = gloading.load_mesh(mesh_path("ico4uv.obj"))
        guv.xatlas_unwrap(m, guv.UnwrapOptions(texture_size=512, padding=3, resolution=2048, chart_iterations=2))
        assert seen["resolution"] == 2048 and seen["padding"] == 12

    def test_bad_options(self):
        with pytest.raises(guv.UVError, match="padding"):
            guv.UnwrapOptions(padding=-1).validate()

    def test_face_limit(self, mesh_path, monkeypatch):
        monkeypatch.setattr(guv.layout, "MAX_XATLAS_FACES", 10)
        with pytest.raises(guv.UVError, match="Decimate"):
            guv.xatlas_unwrap(gloading.load_mesh(mesh_path("teapot.obj")))


class TestGutters:
    def test_fill(self):
        tex = torch.zeros(64, 64, 3)
        mask = torch.zeros(64, 64, dtype=torch.bool)
        mask[10:20, 10:20] = True
        tex[mask] = torch.tensor([0.2, 0.4, 0.6])
        out = guv.fill_gutters(tex, mask, dilate=4)
        assert torch.equal(out[mask], tex[mask])  # painted texels unchanged
        # a ring of 4 texels takes the chart colour exactly; far texels are filled (push-pull), never black
        assert torch.allclose(out[6:24, 6:24], torch.tensor([0.2, 0.4, 0.6]).expand(18, 18, 3), atol=1e-6)
        assert float(out.sum(-1).min()) > 0.5
        assert tex[0, 0].sum() == 0  # input untouched

    def test_chart_mask_matches_uv_area(self, mesh_path):
        m = gloading.load_mesh(mesh_path("fuze.obj"))
        mask = guv.chart_mask(m, 256, 256)
        uv = m.uvs.double()[m.faces]
        area = ((uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1])
                - (uv[:, 1, 1] - uv[:, 0, 1]) * (uv[:, 2, 0] - uv[:, 0, 0])).abs().sum() / 2
        assert float(mask.float().mean()) == pytest.approx(float(area), rel=0.05)
