"""Weight-free measures with known answers: reprojection consistency, coverage, seams, PSNR/SSIM; the oracle
pipeline and its ablations."""

import math

import pytest
import torch

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.errors import GTexError
from comfyui_genesistex.gtex_core.evaluation import ablation as gabl
from comfyui_genesistex.gtex_core.evaluation import coverage as gcov
from comfyui_genesistex.gtex_core.evaluation import metrics as gmet
from comfyui_genesistex.gtex_core.evaluation import oracle as gev
from comfyui_genesistex.gtex_core.evaluation import reprojection as greproj
from comfyui_genesistex.gtex_core.evaluation import seams as gseams
from comfyui_genesistex.gtex_core.render import cameras as gcam


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gloading.load_mesh(mesh_path("fuze.obj"))


@pytest.fixture(scope="module")
def spot(mesh_path):
    m = gloading.load_mesh(mesh_path("spot.obj"))
    return guv.ensure_uvs(m)[0] if m.uvs is None else m


def position_texture(mesh, size):
    """A texture that is a smooth function of the surface point: continuous across every seam."""
    tg = grender.texel_geometry(mesh, size)
    return guv.fill_gutters((0.5 + 0.5 * torch.sin(3 * tg.position)).float(), tg.mask)


def split_quad(colour_a, colour_b):
    """Two triangles sharing the diagonal (0,0,0)-(1,1,0), each with its own UV island and colour."""
    verts = torch.tensor([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=torch.float64)
    faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
    uvs = torch.tensor([[0.05, 0.05], [0.45, 0.05], [0.45, 0.45], [0.55, 0.55], [0.95, 0.95], [0.55, 0.95]],
                       dtype=torch.float64)
    mesh = gmesh.mesh_from_arrays(verts.numpy(), faces.numpy(), uvs.numpy(), source="split quad")
    size = 64
    tex = torch.zeros(size, size, 3)
    tex[size // 2:, :] = torch.tensor(colour_a)  # rows >= 32 are v < 0.5: island a
    tex[:size // 2, :] = torch.tensor(colour_b)
    return mesh, tex


class TestReprojectionConsistency:
    def test_renders_of_one_texture_agree_and_recoloured_views_do_not(self, fuze):
        cams = gcam.make_camera_set([(0, 0), (0, 30), (0, 60)], 128, 128)
        maps = grender.render_view_maps(fuze, cams, fuze.texture, 1.0)
        same = greproj.reprojection_consistency(fuze, cams, maps.color, keep_maps=True)
        assert len(same.pairs) == 6 and all(p.covisible > 50 for p in same.pairs)
        assert same.mean_abs < 0.04  # bilinear resampling only
        shifted = maps.color.clone()
        shifted[1] = (shifted[1] + 0.2).clamp(0, 1) * maps.mask[1, ..., None] + (1 - maps.mask[1, ..., None])
        diff = greproj.reprojection_consistency(fuze, cams, shifted, pairs=[(0, 1), (1, 0), (0, 2)])
        by = {(p.source, p.target): p for p in diff.pairs}
        assert by[(0, 1)].mean_abs > same.mean_abs + 0.12 and by[(1, 0)].mean_abs > same.mean_abs + 0.12
        assert by[(0, 2)].mean_abs < 0.04  # the untouched pair stays consistent
        m = same.error_maps[(0, 1)]
        pair = next(p for p in same.pairs if (p.source, p.target) == (0, 1))
        assert m.shape == (128, 128) and int(torch.isfinite(m).sum()) == pair.covisible

    def test_opposite_views_share_nothing(self, fuze):
        cams = gcam.make_camera_set([(0, 0), (0, 180)], 64, 64, projection="orthographic")
        maps = grender.render_view_maps(fuze, cams, fuze.texture, 1.0)
        rep = greproj.reprojection_consistency(fuze, cams, maps.color)
        assert all(p.covisible < 20 for p in rep.pairs)

    def test_bad_inputs(self, fuze):
        cams = gcam.make_camera_set([(0, 0), (0, 30)], 64, 64)
        with pytest.raises(greproj.QualityError, match=r"images must have shape \(N=2, H, W, 3\)"):
            greproj.reprojection_consistency(fuze, cams, torch.zeros(3, 64, 64, 3))
        with pytest.raises(greproj.QualityError, match=r"view pair \(0, 0\)"):
            greproj.reprojection_consistency(fuze, cams, torch.zeros(2, 64, 64, 3), pairs=[(0, 0)])


class TestCoverage:
    def test_full_and_empty(self, fuze):
        chart = guv.chart_mask(fuze, 256, 256)
        full = gcov.coverage_report(fuze, chart)
        assert full.texel_fraction == 1.0 and full.area_fraction == pytest.approx(1.0) and full.unseen == []
        empty = gcov.coverage_report(fuze, torch.zeros(256, 256, dtype=torch.bool))
        assert empty.texel_fraction == 0.0 and empty.area_fraction == 0.0
        assert sum(u.area_fraction for u in empty.unseen) == pytest.approx(1.0, abs=1e-3)

    def test_front_views_leave_the_back_unseen(self, spot):
        cams = gcam.make_camera_set([(0, -30), (0, 0), (0, 30)], 256, 256)
        _, cov = grender.bake_views(spot, cams, grender.render_view_maps(spot, cams).color, 256)
        rep = gcov.coverage_report(spot, cov)
        assert 0.3 < rep.area_fraction < 0.7
        big = rep.unseen[0]
        assert big.area_fraction > 0.2
        # the largest unseen area is behind (azimuth near 180) and the camera to paint it looks from there
        assert abs(((big.azimuth - 180) + 180) % 360 - 180) < 50 and big.centroid[2] < 0
        assert "of the surface" in big.describe()
        assert [u.area_fraction for u in rep.unseen] == sorted((u.area_fraction for u in rep.unseen), reverse=True)

    def test_direction_angles(self):
        assert gcov.direction_angles(torch.tensor([0.0, 0.0, 1.0])) == pytest.approx((0.0, 0.0))
        assert gcov.direction_angles(torch.tensor([1.0, 0.0, 0.0])) == pytest.approx((0.0, 90.0))
        assert gcov.direction_angles(torch.tensor([0.0, -1.0, 0.0]))[0] == pytest.approx(-90.0)

    def test_coverage_map_colours(self, fuze):
        cov = torch.zeros(64, 64, dtype=torch.bool)
        img = gcov.coverage_map(fuze, cov)
        chart = guv.chart_mask(fuze, 64, 64)
        assert torch.equal(img[chart], torch.tensor([1.0, 0.0, 1.0]).expand(int(chart.sum()), 3))

    def test_bad_mask(self, fuze):
        with pytest.raises(gcov.QualityError, match=r"square \(T, T\) mask, got \(4, 8\)"):
            gcov.coverage_report(fuze, torch.zeros(4, 8, dtype=torch.bool))


class TestSeams:
    def test_split_quad_golden_value(self):
        mesh, tex = split_quad([0.8, 0.2, 0.4], [0.2, 0.2, 0.9])
        rep = gseams.seam_report(mesh, tex)
        assert rep.seam_edges == 1 and rep.samples == 4
        assert rep.seam_mean == pytest.approx((0.6 + 0.0 + 0.5) / 3, abs=1e-5)
        assert rep.expected_mean == pytest.approx(0.0, abs=1e-6) and rep.ratio > 50

    def test_continuous_texture_has_no_seams(self, fuze, spot):
        for mesh in (fuze, spot):
            rep = gseams.seam_report(mesh, position_texture(mesh, 512))
            assert rep.seam_edges > 50
            assert 0.7 < rep.ratio < 1.3, mesh.source

    def test_per_chart_offsets_show(self, spot):
        tex = position_texture(spot, 512)
        faces = gcov.texel_face_ids(spot, 512)
        island = gcov.uv_islands(spot)
        lab = torch.where(faces >= 0, island[faces.clamp_min(0)], torch.full_like(faces, -1))
        gen = torch.Generator().manual_seed(0)
        offset = {int(k): float(torch.rand(1, generator=gen)) * 0.3 - 0.15 for k in torch.unique(lab) if k >= 0}
        shift = torch.zeros(512, 512)
        for k, v in offset.items():
            shift[lab == k] = v
        jumped = guv.fill_gutters((tex + shift[..., None]).clamp(0, 1), faces >= 0)
        base, rep = gseams.seam_report(spot, tex), gseams.seam_report(spot, jumped)
        assert rep.ratio > 3 * base.ratio and rep.seam_mean > base.seam_mean + 0.03
        heat = gseams.seam_map(jumped, rep)
        assert heat.shape == (512, 512, 3) and float(heat[..., 0].max()) == 1.0

    def test_missing_uvs_name_the_core_fix(self):
        bare = gmesh.mesh_from_arrays([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], source="bare")
        with pytest.raises(gmesh.MissingUVsError, match=r"bare has no UVs.*uv\.unwrap"):
            gseams.seam_report(bare, torch.zeros(8, 8, 3))
        with pytest.raises(gmesh.MissingUVsError, match=r"bare has no UVs.*uv\.unwrap"):
            gcov.coverage_report(bare, torch.zeros(8, 8, dtype=torch.bool))

    def test_bad_texture(self, fuze):
        with pytest.raises(gseams.QualityError, match=r"texture must have shape \(T, T, 3\), got \(8, 8\)"):
            gseams.seam_report(fuze, torch.zeros(8, 8))


class TestReconstruction:
    def test_psnr_known_offset(self):
        a = torch.rand(2, 16, 16, 3, generator=torch.Generator().manual_seed(0)) * 0.8
        assert gmet.psnr(a, a + 0.1) == pytest.approx(20.0, abs=1e-4)
        assert gmet.psnr(a, a) == math.inf
        mask = torch.zeros(2, 16, 16, dtype=torch.bool)
        mask[:, :4] = True
        b = a.clone()
        b[:, 8:] += 0.5  # outside the mask: ignored
        assert gmet.psnr(a, b, mask) == math.inf

    def test_ssim_known_values(self):
        a = torch.rand(32, 32, 3, generator=torch.Generator().manual_seed(0))
        assert gmet.ssim(a, a) == pytest.approx(1.0, abs=1e-5)
        # flat images: SSIM is the luminance term (2ab + C1) / (a² + b² + C1)
        c1 = 0.01 ** 2
        x, y = torch.full((32, 32, 3), 0.6), torch.full((32, 32, 3), 0.3)
        assert gmet.ssim(x, y) == pytest.approx((2 * 0.18 + c1) / (0.36 + 0.09 + c1), abs=1e-4)
        noisy = (a + 0.2 * torch.randn(32, 32, 3, generator=torch.Generator().manual_seed(1))).clamp(0, 1)
        assert gmet.ssim(a, noisy) < 0.9

    def test_shape_errors(self):
        with pytest.raises(gmet.MetricError, match="same"):
            gmet.psnr(torch.zeros(4, 4, 3), torch.zeros(4, 5, 3))
        with pytest.raises(gmet.MetricError, match=r"mask must have shape \(4, 4\)"):
            gmet.ssim(torch.zeros(4, 4, 3), torch.zeros(4, 4, 3), torch.ones(4, 5, dtype=torch.bool))


@pytest.fixture(scope="module")
def small():
    return gev.PipelineConfig(view_size=256, texture_size=256, steps=10)


class TestOraclePipeline:
    def test_stages_and_their_effects(self, fuze, small):
        gt = gev.ground_truth_texture(fuze, small.texture_size)
        res = gev.run_pipeline(fuze, small, gt)
        assert [s.name for s in res.stages] == ["sampling", "inpainting", "img2img"]
        assert res.texture.shape == (256, 256, 3) and res.sampled_views.shape == (4, 256, 256, 3)
        m = gev.measure(fuze, res, gt)
        first = gev.measure(fuze, gev.run_pipeline(fuze, gev.PipelineConfig(**{**small.__dict__, "inpainting": False,
                                                                                  "img2img": False}), gt), gt)
        assert m.coverage > first.coverage + 0.05  # inpainting paints what the 4 views missed
        assert m.render_psnr > first.render_psnr + 1.0 and m.render_ssim > first.render_ssim
        assert 0 < m.view_disagreement < 0.3

    def test_consistency_ablation_ordering(self, fuze, small):
        rows = gabl.run_ablation([("fuze", fuze)], small, studies=(("consistency", gabl.CONSISTENCY_ABLATIONS),))
        d = {r.variant: r.measures.view_disagreement for r in rows}
        assert d["style consistency + dynamic alignment"] < d["no consistency"]
        assert d["style consistency"] < d["no consistency"] and d["dynamic alignment"] < d["no consistency"]
        table = gabl.ablation_table(rows)
        assert table.count("| fuze |") == 4 and "view disagreement" in table

    def test_untextured_mesh_gets_a_smooth_ground_truth(self, spot):
        gt = gev.ground_truth_texture(spot, 128)
        assert gt.shape == (128, 128, 3) and 0 <= float(gt.min()) and float(gt.max()) <= 1
        assert gseams.seam_report(spot, gt).ratio < 1.5

    def test_evaluation_mesh_keeps_a_textured_layout(self, mesh_path):
        duck = gloading.load_mesh(mesh_path("Duck.glb"))  # mirrored UVs: GTexUVUnwrap would re-unwrap it
        assert gev.evaluation_mesh(duck) is duck
        raw = gloading.load_mesh(mesh_path("spot.obj"))  # UVs leave [0, 1], no texture
        ev = gev.evaluation_mesh(raw)
        assert ev.texture is None and float(ev.uvs.min()) >= 0 and float(ev.uvs.max()) <= 1

    def test_default_ablation_meshes_ship_with_the_package(self):
        assert all(p.is_file() for p in gabl.DEFAULT_MESHES)
        ((name, mesh),) = gabl.default_meshes()
        assert name == "spot.obj" and mesh.uvs is not None

    def test_errors_share_the_base(self):
        for err in (gcov.QualityError, gmet.MetricError, gev.EvaluationError):
            assert issubclass(err, GTexError)
        assert greproj.QualityError is gseams.QualityError is gcov.QualityError

    def test_bad_config(self, fuze):
        with pytest.raises(gev.EvaluationError, match="view_size must be a positive multiple of 8, got 100"):
            gev.run_pipeline(fuze, gev.PipelineConfig(view_size=100))
