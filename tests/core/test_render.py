import pytest
import torch
import trimesh

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core.render import cameras as gcam


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gloading.load_mesh(mesh_path("fuze.obj"))  # valid own UVs + 1024² texture


def psnr(a, b):
    return float(10 * torch.log10(1.0 / ((a - b) ** 2).mean()))


class TestInverseRender:
    def test_round_trip_on_visible_texels(self, fuze):
        """R^-1(R(T)) = T on visible texels, up to resampling error."""
        cams = gcam.make_camera_set(gcam.PAPER_INPAINTING, 512, 512)
        views = grender.render_geometry(fuze, cams)
        texels = grender.texel_geometry(fuze, 512)
        tviews = grender.texel_views(texels, views)
        tex = torch.nn.functional.interpolate(fuze.texture.permute(2, 0, 1)[None], size=512, mode="area")[0]
        tex = tex.permute(1, 2, 0)
        back = torch.stack([grender.inverse_render(grender.render_texture(v, tex), tv) for v, tv in zip(views, tviews)])
        merged, coverage = grender.merge_textures(back, tviews, temperature=0.1)
        assert float(coverage.float().sum() / texels.mask.float().sum()) > 0.85
        assert psnr(merged[coverage], tex[coverage]) > 27.0
        # every view alone reproduces the texels it sees
        for b, tv in zip(back, tviews):
            assert psnr(b[tv.visible], tex[tv.visible]) > 24.0

    def test_inverse_render_latent_resolution(self, fuze):
        """A 1/8-resolution image (a latent) maps to the same texels as the full view."""
        cams = gcam.make_camera_set([(0, 0)], 256, 256)
        view = grender.render_geometry(fuze, cams)[0]
        tv = grender.texel_view(grender.texel_geometry(fuze, 128), view)
        const = torch.full((32, 32, 4), 0.7)
        out = grender.inverse_render(const, tv)
        assert out.shape == (128, 128, 4)
        assert torch.allclose(out[tv.visible], torch.full((int(tv.visible.sum()), 4), 0.7))
        assert torch.equal(out[~tv.visible], torch.zeros(int((~tv.visible).sum()), 4))

    def test_occluded_texels_invisible(self):
        # a small sphere hidden behind a big box: none of its texels may be seen from the front
        ball = trimesh.creation.icosphere(2, radius=0.2).apply_translation((0, 0, -0.6))
        wall = trimesh.creation.box(extents=(1.2, 1.2, 0.2)).apply_translation((0, 0, 0.3))
        both = trimesh.util.concatenate([ball, wall])
        m = gmesh.mesh_from_arrays(both.vertices, both.faces)
        from comfyui_genesistex.gtex_core import uv as guv
        m = guv.xatlas_unwrap(m, guv.UnwrapOptions(texture_size=256))
        texels = grender.texel_geometry(m, 256)
        front = grender.render_geometry(m, gcam.make_camera_set([(0, 0)], 256, 256))[0]
        back = grender.render_geometry(m, gcam.make_camera_set([(0, 180)], 256, 256))[0]
        tv_front, tv_back = grender.texel_view(texels, front), grender.texel_view(texels, back)
        centre = (torch.tensor([0.0, 0.0, -0.6]) - torch.tensor(m.center)) * m.scale
        on_ball = texels.mask & ((texels.position - centre).norm(dim=-1) < 0.21 * m.scale)
        assert int(on_ball.sum()) > 100
        assert not bool((tv_front.visible & on_ball).any())
        # about half the ball faces the back camera; erosion and grazing angles take some (measured 31%)
        assert bool((tv_back.visible & on_ball).sum() > 0.25 * on_ball.sum())


class TestMaps:
    def test_depth_hint(self, fuze):
        view = grender.render_geometry(fuze, gcam.make_camera_set([(0, 30)], 128, 128))[0]
        hint = grender.depth_hint(view)
        assert float(hint[~view.mask].abs().max()) == 0.0
        fg = hint[view.mask]
        assert float(fg.max()) == pytest.approx(1.0) and float(fg.min()) == pytest.approx(0.1)
        # near = bright: the brightest pixel is the nearest one
        d = view.frags.depth
        assert int(hint.flatten().argmax()) == int(torch.where(view.mask, d, torch.inf).flatten().argmin())

    def test_similarity_sphere(self):
        s = trimesh.creation.icosphere(4)
        m = gmesh.mesh_from_arrays(s.vertices, s.faces)
        view = grender.render_geometry(m, gcam.make_camera_set([(0, 0)], 64, 64, distance=10))[0]
        sim = view.similarity
        assert float(sim[32, 32]) == pytest.approx(1.0, abs=1e-2)  # centre faces the camera
        assert float(sim[view.mask].min()) < 0.3  # silhouette is grazing
        assert float(sim.max()) <= 1.0 + 1e-6

    def test_normal_map_front_faces_camera(self):
        s = trimesh.creation.icosphere(4)
        m = gmesh.mesh_from_arrays(s.vertices, s.faces)
        view = grender.render_geometry(m, gcam.make_camera_set([(30, 70)], 64, 64))[0]
        nm = grender.normal_map(view)
        assert torch.allclose(nm[32, 32], torch.tensor([0.5, 0.5, 1.0]), atol=0.02)
        assert nm[32, 60, 0] > 0.8  # right edge normal points right
        assert nm[4, 32, 1] > 0.8   # top edge normal points up

    def test_render_view_maps_shapes(self, fuze):
        cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 64, 48)
        maps = grender.render_view_maps(fuze, cams)
        assert maps.depth.shape == (4, 48, 64) and maps.normal.shape == (4, 48, 64, 3)
        assert maps.mask.shape == (4, 48, 64) and maps.color.shape == (4, 48, 64, 3)
        assert float(maps.color.min()) >= 0 and float(maps.color.max()) <= 1
        # background of the colour render is the background level
        assert torch.allclose(maps.color[maps.mask == 0], torch.ones(int((maps.mask == 0).sum()), 3))

    def test_texture_needs_uvs(self):
        s = trimesh.creation.icosphere(1)
        m = gmesh.mesh_from_arrays(s.vertices, s.faces)
        with pytest.raises(gmesh.MissingUVsError, match=r"no UVs.*uv\.unwrap") as info:
            grender.render_view_maps(m, gcam.make_camera_set([(0, 0)], 32, 32), torch.zeros(8, 8, 3))
        assert "GTex" not in str(info.value)  # core messages do not name UI nodes


class TestMerge:
    def _tviews(self, sims, vis):
        return [grender.TexelView(torch.tensor(v), torch.tensor(s), torch.zeros(2, 2, 2), (8, 8),
                                  torch.tensor(v).reshape(-1).nonzero()[:, 0], torch.zeros(0, 2))
                for s, v in zip(sims, vis)]

    def test_softmax_weights_hand_case(self):
        tv = self._tviews([[[0.9, 0.5], [0.0, 0.0]], [[0.1, 0.5], [0.7, 0.0]]],
                          [[[True, True], [False, False]], [[True, True], [True, False]]])
        w = grender.softmax_weights(tv, temperature=0.5, falloff=False)  # the paper's plain softmax
        e = torch.exp(torch.tensor([0.9, 0.1]) / 0.5)
        assert torch.allclose(w[:, 0, 0], e / e.sum())
        assert torch.allclose(w[:, 0, 1], torch.tensor([0.5, 0.5]))
        assert torch.allclose(w[:, 1, 0], torch.tensor([0.0, 1.0]))  # unseen by view 0: excluded
        assert torch.equal(w[:, 1, 1], torch.zeros(2))  # seen by none
        textures = torch.stack([torch.full((2, 2, 3), 1.0), torch.full((2, 2, 3), 3.0)])
        merged, coverage = grender.merge_textures(textures, tv, temperature=0.5, falloff=False)
        assert coverage.tolist() == [[True, True], [True, False]]
        assert torch.allclose(merged[0, 1], torch.full((3,), 2.0))
        assert torch.allclose(merged[1, 0], torch.full((3,), 3.0))

    def test_bad_temperature(self):
        tv = self._tviews([[[0.0, 0.0], [0.0, 0.0]]], [[[True, True], [True, True]]])
        for bad in (0.0, -1.0, float("nan")):
            with pytest.raises(grender.RenderError, match="temperature"):
                grender.softmax_weights(tv, bad)

    def test_falloff_hand_case(self):
        tv = self._tviews([[[0.9, 0.5], [0.0, 0.0]], [[0.1, 0.5], [0.7, 0.0]]],
                          [[[True, True], [False, False]], [[True, True], [True, False]]])
        sim = torch.stack([t.similarity for t in tv])
        vis = torch.stack([t.visible for t in tv])
        w = grender.similarity_softmax(sim, vis, temperature=0.5)
        s = torch.tensor([0.9, 0.1])
        e = s * torch.exp(s / 0.5)
        assert torch.allclose(w[:, 0, 0], e / e.sum())
        assert torch.allclose(w[:, 0, 1], torch.tensor([0.5, 0.5]))
        assert torch.allclose(w[:, 1, 0], torch.tensor([0.0, 1.0]))  # a single view keeps all of the texel

    def test_no_step_where_a_view_stops_seeing(self):
        # view A turns away across a strip of texels (cos 0.6 -> 0, then unseen); view B sees it all at cos 0.8
        cos_a = torch.linspace(0.6, -0.2, 81)
        sim = torch.stack([cos_a.clamp_min(0), torch.full((81,), 0.8)])[:, None]
        vis = torch.stack([cos_a > 0, torch.ones(81, dtype=torch.bool)])[:, None]
        for temperature in (1.0, grender.BAKE_TEMPERATURE):
            w = grender.similarity_softmax(sim, vis, temperature)[0, 0]
            assert float(w.diff().abs().max()) < 0.02, temperature  # smooth to 0 at A's edge
            plain = grender.similarity_softmax(sim, vis, temperature, falloff=False)[0, 0]
            last = int(vis[0, 0].nonzero().max())
            if temperature == 1.0:  # the plain softmax drops from ~0.33 to 0 at the edge: a seam
                assert float(plain[last]) > 0.3 and float(plain[last + 1]) == 0.0

    def test_default_bake_takes_the_most_frontal_view(self, mesh_path):
        from comfyui_genesistex.gtex_core import uv as guv

        spot = guv.ensure_uvs(gloading.load_mesh(mesh_path("spot.obj")))[0]
        texels = grender.texel_geometry(spot, 256)
        # the paper's 512² views (at low view sizes the depth test rejects most inclined texels: few seen twice)
        cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 512, 512)
        tviews = [grender.texel_view(texels, v) for v in grender.render_geometry(spot, cams)]
        sim = torch.stack([t.similarity for t in tviews])
        vis = torch.stack([t.visible for t in tviews])
        ranked = torch.where(vis, sim, torch.full_like(sim, -1)).sort(0, descending=True)
        sel = (vis.sum(0) >= 2) & (ranked.values[0] >= 0.8)
        assert int(sel.sum()) > 100

        def second_weight(**kwargs):
            w = grender.softmax_weights(tviews, **kwargs)
            return w.gather(0, ranked.indices[1:2])[0][sel]

        assert float(second_weight().max()) < 0.05
        assert float(second_weight(temperature=1.0, falloff=False).mean()) > 0.3  # the paper's 1: near an average
