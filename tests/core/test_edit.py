"""Local re-texturing: edit masks (UV and lifted from a view), grow/feather, keeping texels, and oracle edits of a
textured mesh (Duck) where kept texels must come out untouched and the edge must not show a seam."""

from __future__ import annotations

import pytest
import torch

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core.diffusion import sampling as gs
from comfyui_genesistex.gtex_core.errors import GTexError
from comfyui_genesistex.gtex_core.evaluation import edits, oracle
from comfyui_genesistex.gtex_core.refine import edit as gedit
from comfyui_genesistex.gtex_core.render import cameras as gcam


@pytest.fixture(scope="module")
def duck(mesh_path):
    return oracle.evaluation_mesh(gloading.load_mesh(str(mesh_path("Duck.glb"))))


class TestMasks:
    def test_shapes_and_resampling(self):
        m = torch.zeros(1, 64, 64)
        m[0, 16:48, 16:48] = 1
        out = gedit.as_texel_mask(m, 32)
        assert out.shape == (32, 32) and float(out[16, 16]) == 1 and float(out[0, 0]) == 0
        assert float(out.sum()) == pytest.approx(16 * 16)  # area resampling keeps the area

    @pytest.mark.parametrize(("shape", "match"), [((2, 8, 8), "one mask"), ((1, 8, 16), "square"), ((8,), "one")])
    def test_bad_shapes_are_named(self, shape, match):
        with pytest.raises(gedit.EditError, match=match):
            gedit.as_texel_mask(torch.zeros(shape), 8)

    def test_nan_is_refused(self):
        with pytest.raises(gedit.EditError, match="NaN"):
            gedit.as_texel_mask(torch.full((1, 8, 8), float("nan")), 8)

    def test_grow_and_feather(self):
        m = torch.zeros(64, 64)
        m[28:36, 28:36] = 1
        out = gedit.grow_and_feather(m, grow=2, feather=6)
        assert bool((out[26:38, 26:38] == 1).all())  # the region and its grown rim stay fully editable
        assert 0 < float(out[32, 40]) < 1  # a soft band outside
        assert float(out[32, 60]) == 0 and float(out[2, 2]) == 0  # far away: kept
        row = out[32, 37:48]
        assert bool((row[1:] <= row[:-1] + 1e-6).all())  # falls off monotonically
        charts = torch.ones(64, 64, dtype=torch.bool)
        charts[:, 40:] = False
        assert float(gedit.grow_and_feather(m, 2, 6, charts)[:, 40:].max()) == 0

    def test_keep_outside_is_exact_where_the_mask_is_zero(self):
        new, old = torch.rand(16, 16, 3), torch.rand(16, 16, 3)
        mask = torch.zeros(16, 16)
        mask[4:12, 4:12] = 1
        mask[3, 4:12] = 0.5
        out = gedit.keep_outside(new, old, mask)
        assert torch.equal(out[mask == 0], old[mask == 0])
        assert torch.equal(out[mask == 1], new[mask == 1])
        assert torch.allclose(out[3, 5], 0.5 * (new[3, 5] + old[3, 5]))
        with pytest.raises(gedit.EditError, match="same size"):
            gedit.keep_outside(new, old, mask[:8])


class TestLiftViewMask:
    def test_a_full_frame_stroke_covers_what_the_view_sees_and_not_the_back(self, duck):
        cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 128, 128, name="sampling")
        lifted = gedit.lift_view_mask(duck, cams[0], torch.ones(128, 128), 128)
        texels = grender.texel_geometry(duck, 128)
        seen = grender.texel_view(texels, grender.view_geometry(duck, cams[0], 128, 128)).visible
        assert bool((lifted[seen] > 0.99).all())
        assert float(lifted[~seen].max()) == 0  # the far side is never reached through the mesh
        back = gedit.lift_view_mask(duck, cams[2], torch.ones(128, 128), 128)  # the opposite view
        assert float((lifted * back).sum()) < 0.05 * float(lifted.sum())

    def test_a_stroke_off_the_mesh_lifts_nothing(self, duck):
        cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 64, 64, name="sampling")
        corner = torch.zeros(64, 64)
        corner[:3, :3] = 1
        assert float(gedit.lift_view_mask(duck, cams[0], corner, 64).max()) == 0


class TestKnownContent:
    def test_a_fully_kept_view_samples_to_the_known_latents(self):
        """keep = 1 on the whole foreground: every step's estimate there is the known latents, so with a denoiser
        that returns its input's estimate unchanged the result is the known latents."""
        n, c, h, w = 2, 4, 8, 8
        known = torch.rand(n, c, h, w)
        views = gs.LatentViews(mask=torch.ones(n, 1, h, w),
                               render_grid=torch.zeros(n, h, w, 2), inverse_grid=torch.zeros(n, 16, 16, 2),
                               visible=torch.ones(n, 1, 16, 16, dtype=torch.bool),
                               weights=torch.full((n, 1, 16, 16), 0.5),
                               covered=torch.ones(1, 1, 16, 16, dtype=torch.bool))
        noise = gs.SamplerNoise.generate((n, c, h, w), 4, 0)
        sigmas = torch.tensor([10.0, 3.0, 1.0, 0.3, 0.0])
        calls = []

        def denoiser(x, sigma):
            calls.append(x)
            return known + 0.0 * x

        out = gs.texture_space_sampling(denoiser, sigmas, views, noise, torch.zeros(4),
                                        known=gs.KnownContent(known, torch.ones(n, 1, h, w)))
        assert torch.allclose(out, known)
        # the first step's input is the known latents plus the step's noise (inpainting's tie)
        assert torch.allclose(calls[0], known + 10.0 * noise.eps_init, atol=1e-5)

    def test_shapes_must_match(self):
        views = gs.LatentViews(mask=torch.ones(1, 1, 8, 8), render_grid=torch.zeros(1, 8, 8, 2),
                               inverse_grid=torch.zeros(1, 16, 16, 2),
                               visible=torch.ones(1, 1, 16, 16, dtype=torch.bool),
                               weights=torch.ones(1, 1, 16, 16), covered=torch.ones(1, 1, 16, 16, dtype=torch.bool))
        noise = gs.SamplerNoise.generate((1, 4, 8, 8), 2, 0)
        with pytest.raises(gs.SamplingError, match="does not match"):
            gs.texture_space_sampling(lambda x, s: x, torch.tensor([5.0, 1.0, 0.0]), views, noise, torch.zeros(2),
                                      known=gs.KnownContent(torch.zeros(1, 4, 4, 4), torch.ones(1, 1, 4, 4)))


class TestOracleEdit:
    """The whole pipeline on oracle models, editing a disc drawn on Duck's front view."""

    @pytest.fixture(scope="class")
    @staticmethod
    def setup(duck):
        size, tex = 128, 256
        truth = oracle.ground_truth_texture(duck, tex)
        charts = edits.charts_of(duck, tex)
        region = (edits.disc_on_front_view(duck, size, tex) >= 0.5).float()
        assert 0.01 < float(region[charts].mean()) < 0.2
        old = edits.damaged(truth, region)
        cfg = oracle.PipelineConfig(view_size=size, texture_size=tex, steps=4)
        return duck, cfg, truth, charts, region, old

    def _run(self, setup, edit, refine=False):
        duck, cfg, truth, charts, region, old = setup
        if not refine:  # sampling only
            cfg = oracle.PipelineConfig(view_size=cfg.view_size, texture_size=cfg.texture_size, steps=cfg.steps,
                                        inpainting=False, img2img=False)
        result = oracle.run_pipeline(duck, cfg, truth, edit=edit)
        return edits.edit_measures(result.texture, old, truth, region if edit is None else edit.mask, charts)

    def test_kept_texels_are_untouched_and_the_region_is_repainted(self, setup):
        _, _, _, charts, region, old = setup
        soft = gedit.grow_and_feather(region, 2, 6, charts)
        m = self._run(setup, oracle.EditInputs(old, soft), refine=True)  # sampling, inpainting, img2img
        before = self._run(setup, None)  # the whole texture re-sampled
        assert m.kept_max_change == 0 and m.kept_psnr == float("inf")
        assert before.kept_max_change > 20  # without an edit mask the kept part changes
        assert m.edited_psnr > 25  # the region now shows the oracle's (true) content, not the grey paint
        assert m.edge_ratio < 1.5  # no seam along the edge: steps there are like those inside

    def test_a_hard_edge_shows_the_seam_feathering_removes(self, setup):
        _, _, _, charts, region, old = setup
        hard = self._run(setup, oracle.EditInputs(old, region))
        soft = self._run(setup, oracle.EditInputs(old, gedit.grow_and_feather(region, 2, 6, charts)))
        assert hard.kept_max_change == 0
        assert hard.edge_ratio > 2 * soft.edge_ratio


class TestEditNodeInputs:
    """GTexEditMask / GTexMeshTexture / the sampler's texture input, called outside ComfyUI: each bad input is
    refused before any rasterization, naming the node, the input and what it should be."""

    @pytest.fixture(scope="class")
    @staticmethod
    def cams():
        return gcam.make_camera_set(gcam.PAPER_SAMPLING, 64, 64, name="sampling")

    @staticmethod
    def _make(mesh, **kw):
        from comfyui_genesistex.nodes import edit_nodes

        return edit_nodes.GTexEditMask().make(mesh, 64, 0, 0.0, **kw)

    def test_nan_in_a_view_mask_is_named(self, duck, cams, monkeypatch):
        monkeypatch.setattr(grender, "view_geometry", None)  # no rasterization before the checks
        mask = torch.ones(1, 64, 64)
        mask[0, :4, :5] = float("nan")  # used to lift to 0 there and be reported as "covers no texel"
        with pytest.raises(GTexError, match=r"^GTexEditMask: view_mask has NaN values at 20 pixels.*\[0, 1\]"):
            self._make(duck, view_mask=mask, cameras=cams)
        mask[0, 10, 10] = float("inf")
        with pytest.raises(GTexError, match="NaN values at 20 and infinite values at 1 pixels"):
            self._make(duck, view_mask=mask, cameras=cams)

    @pytest.mark.parametrize("shape", [(1, 13, 7), (13, 7), (1, 0, 0), (1, 64, 32)])
    def test_a_view_mask_of_another_shape_names_both_shapes(self, duck, cams, shape):
        # 13x7 used to blame the camera set ("width must be a multiple of 8, got 7")
        with pytest.raises(GTexError) as info:
            self._make(duck, view_mask=torch.ones(shape), cameras=cams)
        text = str(info.value)
        assert text.startswith("GTexEditMask: view_mask is ") and f"{shape[-2]}x{shape[-1]} (H x W)" in text
        assert "views are 64x64 (H x W)" in text and "width" not in text

    def test_a_view_mask_scaled_with_the_views_aspect_ratio_is_lifted_as_before(self, duck, cams):
        small = torch.zeros(1, 64, 64)
        small[0, 16:48, 16:48] = 1
        big = small.repeat_interleave(3, 1).repeat_interleave(3, 2)  # 192x192: the render upscaled
        charts = grender.texel_geometry(duck, 64).mask
        before = gedit.lift_view_mask(duck, cams.resized(192, 192)[0], big[0], 64) * charts  # the camera set resized
        out = self._make(duck, view_mask=big, cameras=cams)[0][0]
        assert float(out.sum()) > 0 and torch.equal(out, before)
        odd = small.repeat_interleave(2, 1).repeat_interleave(2, 2)[:, :127, :127]  # 127x127: no multiple of 8
        assert float(self._make(duck, view_mask=odd, cameras=cams)[0].sum()) > 0

    def test_an_empty_uv_mask_names_the_shapes(self, duck):
        # used to fail inside F.interpolate with a bare RuntimeError
        with pytest.raises(GTexError, match=r"^GTexEditMask: uv_mask is empty: expected one square mask "
                                                  r"\(1, T, T\), e.g. \(1, 64, 64\).*got \(1, 0, 0\)"):
            self._make(duck, uv_mask=torch.zeros(1, 0, 0))

    def test_nan_in_a_uv_mask_is_named(self, duck):
        mask = torch.ones(1, 64, 64)
        mask[0, 0, :3] = float("nan")
        with pytest.raises(GTexError, match="^GTexEditMask: uv_mask has NaN values at 3 texels"):
            self._make(duck, uv_mask=mask)

    def test_nan_texture_into_the_sampler_is_named(self):
        from comfyui_genesistex.nodes import sampler_nodes

        tex = torch.rand(1, 32, 32, 3)
        tex[0, 3, 4, 1] = float("nan")  # clamp keeps NaN: it used to reach sampling as the kept texture
        mask = torch.ones(1, 32, 32)
        with pytest.raises(GTexError, match="^GTexTextureSpaceSampler: texture has NaN values at 1 texels"):
            sampler_nodes._edit_inputs(tex, mask, 32)
        tex[0, 3, 4, 1] = float("inf")
        with pytest.raises(GTexError, match="^GTexTextureSpaceSampler: texture has infinite values at 1"):
            sampler_nodes._edit_inputs(tex, mask, 32)
        mask[0, 0, 0] = float("nan")
        with pytest.raises(GTexError, match="^GTexTextureSpaceSampler: edit_mask has NaN values at 1"):
            sampler_nodes._edit_inputs(torch.rand(1, 32, 32, 3), mask, 32)

    def test_a_nan_mesh_texture_is_named(self, duck, monkeypatch):
        from comfyui_genesistex.nodes import edit_nodes

        tex = duck.texture.clone()
        tex[:2, :2] = float("nan")  # e.g. a core MESH whose texture holds NaN
        mesh = gmesh.mesh_from_arrays(duck.vertices, duck.faces, uvs=duck.uvs, texture=tex, source="nan.glb")
        monkeypatch.setattr(grender, "texel_geometry", None)  # no rasterization before the check
        with pytest.raises(GTexError, match=r"^GTexMeshTexture: the texture of mesh \(nan.glb\) has NaN "
                                                  r"values at 4 texels"):
            edit_nodes.GTexMeshTexture().texture(mesh, 0)
