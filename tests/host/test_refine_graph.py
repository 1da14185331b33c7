"""Sampler -> GTexRefInpaint -> GTexImg2ImgRefine -> GTexExportGLB with the tiny models, and bad inputs."""

from __future__ import annotations

import re

import pytest
import torch

from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core.refine import epochs as grefine
from comfyui_genesistex.headless.workflows import Output, PromptBuilder

from . import harness
from .test_sampler_graph import sampler_prompt

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host


def refine_prompt(host, strength=0.35, texture_src=("gtex", 0), coverage_src=("gtex", 1)):
    """The sampler graph (two views leave the sides blank) -> inpainting -> img2img -> export."""
    p = sampler_prompt(host, steps=2, views="0, 180")
    del p["sink"]
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    icams = g.add("icams", "GTexCameraSet", preset="custom", elevations="0, 0, 60",
                  azimuths="90, 270, 0", width=128, height=128)
    models = {"model": Output("ckpt", 0), "positive": Output("pos", 0), "negative": Output("neg", 0),
              "vae": Output("ckpt", 2), "mesh": Output("uv", 0), "control_net": Output("cnet", 0)}
    inpaint = g.add("inpaint", "GTexRefInpaint", **models, texture=Output(*texture_src),
                    coverage=Output(*coverage_src), cameras=icams, seed=3, steps=2, cfg=5.0, blur_radius=4,
                    reference_cameras=Output("cams", 0))
    rcams = g.add("rcams", "GTexCameraSet", preset="custom", azimuths="0, 90", width=128,
                  height=128)
    img2img = g.add("img2img", "GTexImg2ImgRefine", **models, texture=inpaint, cameras=rcams, strength=strength,
                    seed=4, steps=2, cfg=5.0)
    g.add("export", "GTexExportGLB", mesh=Output("uv", 0), texture=img2img, filename_prefix="GenesisTex/refined",
          fill_gutters=True)
    p.update(g.prompt())
    return p


def test_refinement_graph(plugin_host, inputs):
    r = plugin_host.run_prompt(refine_prompt(plugin_host))
    sampled, sampled_cov = r.output("gtex", 0), r.output("gtex", 1)
    tex, cov, views, mode, info = (r.output("inpaint", k) for k in range(5))
    assert tex.shape == sampled.shape and cov.shape == sampled_cov.shape
    assert float(cov.sum()) > float(sampled_cov.sum())  # the sides got painted
    painted = sampled_cov[0] > 0.5
    # painted texels change only where they blend into a new patch (the blurred mask's falloff): most never do
    kept = (tex[0][painted] == sampled[0][painted]).all(-1)
    assert 0.5 < float(kept.float().mean()) < 1.0
    # the region canvas (the default): shown as reference | the whole view as painted
    assert views.shape[1:] == (128, 256, 3)
    assert "noise-mask inpainting" in mode
    # the model work counts the host's own UNet calls: 2 steps per batch, cond and uncond in one call; views
    # that do not interact share a call, on the CPU too (their canvases are small: fitting_batch)
    painted_views = views.shape[0]
    batches = int(re.search(rf"inpainted {painted_views} of 3 views in (\d+) batches", info)[1])
    assert 1 <= batches < painted_views
    work = re.search(r"(\d+) model calls, ([\d,]+) latent pixels", info)
    assert int(work[1]) == 2 * batches
    # each canvas at most the compact one (11 x 22 latents for 128² views), and at least half a view each way
    assert 2 * painted_views * 2 * 8 * 16 <= int(work[2].replace(",", "")) <= 2 * painted_views * 2 * 11 * 22
    refined, rviews, rinfo = (r.output("img2img", k) for k in range(3))
    assert refined.shape == tex.shape and rviews.shape == (2, 128, 128, 3)  # whole views
    # img2img repaints the part of each view around the object (crop_views, the default): 2 steps x 2 prompts;
    # the two views share their calls (batch_overlap's default), their parts grown to the larger's size
    mesh, rcams = r.output("uv", 0), r.output("rcams", 0)
    regions = [grefine.content_region(grender.view_geometry(mesh, cam, 128, 128).mask, 128 * 128) for cam in rcams]
    assert all(reg is not None for reg in regions) and regions[0][2:] != regions[1][2:]
    w, h = (max(reg[k] for reg in regions) // 8 for k in (2, 3))
    assert f"2 model calls, {2 * 2 * 2 * w * h:,} latent pixels" in rinfo
    # the sampler: both views in every call; this host runs cond and uncond apart there (their ControlNets differ)
    assert f"{2 * 2 * 2 * 16 * 16:,} latent pixels" in r.output("gtex", 4)
    assert torch.isfinite(refined).all() and not torch.equal(refined, tex)
    assert r.output("export", 0).startswith("GenesisTex/refined_")
    assert (plugin_host.output_dir / r.output("export", 0)).is_file()


def test_histogram_match_node(plugin_host):
    src = torch.rand(2, 16, 16, 3, generator=torch.Generator().manual_seed(0))
    ref = torch.rand(1, 16, 16, 3, generator=torch.Generator().manual_seed(1)) * 0.5
    mask = torch.zeros(2, 16, 16)
    mask[:, 4:12, 4:12] = 1
    plugin_host.put_value("hm_src", src)
    plugin_host.put_value("hm_ref", ref)
    plugin_host.put_value("hm_mask", mask)
    r = plugin_host.run_prompt({
        "s": {"class_type": "GTexTestValue", "inputs": {"key": "hm_src"}},
        "r": {"class_type": "GTexTestValue", "inputs": {"key": "hm_ref"}},
        "m": {"class_type": "GTexTestValue", "inputs": {"key": "hm_mask"}},
        "hm": {"class_type": "GTexHistogramMatch", "inputs": {"source": ["s", 0], "reference": ["r", 0],
                                                             "space": "rgb", "source_mask": ["m", 0]}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["hm", 0]}},
    })
    out = r.output("hm", 0)
    assert torch.equal(out[mask == 0], src[mask == 0])
    assert float(out[mask == 1].max()) <= 0.5 + 1e-6


class TestBadInput:
    def test_mismatched_texture_and_coverage(self, plugin_host, inputs):
        plugin_host.put_value("small_cov", torch.ones(1, 64, 64))
        p = refine_prompt(plugin_host, coverage_src=("cov", 0))
        p["cov"] = {"class_type": "GTexTestValue", "inputs": {"key": "small_cov"}}
        r = plugin_host.run_prompt(p, check=False)
        assert "coverage mask is (64, 64) but the texture is (128, 128)" in r.error_summary()

    def test_non_square_texture(self, plugin_host, inputs):
        plugin_host.put_value("wide_tex", torch.rand(1, 128, 256, 3))
        p = refine_prompt(plugin_host, texture_src=("tex", 0))
        p["tex"] = {"class_type": "GTexTestValue", "inputs": {"key": "wide_tex"}}
        r = plugin_host.run_prompt(p, check=False)
        assert "must be square" in r.error_summary()

    def test_strength_outside_range(self, plugin_host, inputs):
        with pytest.raises(harness.PromptValidationError) as e:
            plugin_host.run_prompt(refine_prompt(plugin_host, strength=0.0))
        assert "strength" in str(e.value)


def test_inpainting_checkpoint_uses_host_inpaint_conditioning(plugin_host, inputs):
    """A 9-channel (inpainting) UNet gets the host's inpaint conditioning; the node says so."""
    tex = torch.rand(1, 128, 128, 3, generator=torch.Generator().manual_seed(5))
    cov = torch.zeros(1, 128, 128)
    cov[:, :, :64] = 1
    plugin_host.put_value("ip_tex", tex)
    plugin_host.put_value("ip_cov", cov)
    p = refine_prompt(plugin_host, texture_src=("tex", 0), coverage_src=("cov", 0))
    p["ckpt"]["inputs"]["arch"] = "sd15_inpaint"
    p["cnet"]["inputs"]["arch"] = "sd15_inpaint"
    p["tex"] = {"class_type": "GTexTestValue", "inputs": {"key": "ip_tex"}}
    p["cov"] = {"class_type": "GTexTestValue", "inputs": {"key": "ip_cov"}}
    for k in ("gtex", "img2img", "export", "sched", "cams"):
        p.pop(k)
    p["inpaint"]["inputs"].pop("reference_cameras")
    p["sink"] = {"class_type": "GTexTestSink", "inputs": {"value": ["inpaint", 0]}}
    r = plugin_host.run_prompt(p)
    assert "inpainting checkpoint" in r.output("inpaint", 3)
    out, new_cov = r.output("inpaint", 0), r.output("inpaint", 1)
    kept = (out[cov > 0.5] == tex[cov > 0.5]).all(-1)  # painted texels outside the patches' falloff
    assert float(kept.float().mean()) > 0.5 and float(new_cov.sum()) > float(cov.sum())


def test_img2img_strength_is_the_fraction_of_the_schedule(plugin_host, inputs):
    """strength 0.35 re-noises each rendering to timestep 349 of the model's 1000 and runs all steps below it
    (the host's ddim with denoise spread its own schedule differently); eta 1 (the paper's) by default."""
    p = refine_prompt(plugin_host, strength=0.35)
    p["rec"] = {"class_type": "GTexTestRecordCalls", "inputs": {"model": ["ckpt", 0], "key": "i2i_sigmas"}}
    p["img2img"]["inputs"]["model"] = ["rec", 0]
    r = plugin_host.run_prompt(p)
    calls = plugin_host.node_class_mappings["GTexTestRecordCalls"].RECORDS["i2i_sigmas"]
    # 2 steps; the 2 views share each step's call (they hardly overlap: batch_overlap), cond and uncond in it
    assert [c["batch"] for c in calls] == [2 * 2, 2 * 2]
    betas = torch.linspace(0.00085 ** 0.5, 0.012 ** 0.5, 1000, dtype=torch.float64) ** 2
    alphas = torch.cumprod(1 - betas, 0)
    grid = ((1 - alphas) / alphas).sqrt()
    # every image: t = 349, then round(1000 * 0.35 / 2) - 1 = 174
    for call, t in zip(calls, (349, 174)):
        assert call["sigma"].reshape(-1).tolist() == pytest.approx([float(grid[t])] * 4, rel=1e-3)
    assert r.output("img2img", 0).shape == r.output("inpaint", 0).shape


class TestBatchedDiffusion:
    """The host side of batching: a view comes out of a batch as it comes out alone, and batches fit memory."""

    @pytest.fixture(scope="class")
    def tiny(self, plugin_host):
        import nodes as host_nodes

        model, clip, vae = plugin_host.node_class_mappings["GTexTestTinyCheckpoint"]().load(0, "sd15")
        (cond,) = host_nodes.CLIPTextEncode().encode(clip, "a duck")
        return model, cond, vae, harness.plugin_module(plugin_host, "nodes._diffusion")

    def test_a_batch_equals_its_images_alone(self, tiny, monkeypatch):
        model, cond, vae, models = tiny
        # the host's VAE encode samples its posterior from the global RNG (negligible for real VAEs, large for the
        # random tiny one): its mean here, so what is compared is the sampling's own noise, per image
        monkeypatch.setattr(vae.first_stage_model.regularization, "sample", False)
        g = torch.Generator().manual_seed(0)
        images, masks = torch.rand(2, 64, 128, 3, generator=g), (torch.rand(2, 64, 128, generator=g) > 0.5).float()
        settings = dict(steps=2, cfg=5.0, denoise=1.0, eta=1.0)  # ancestral steps: fresh noise every step
        together = models.diffuse_images(model, cond, cond, vae, images, seeds=[7, 8], masks=masks, **settings)
        for i, seed in enumerate((7, 8)):
            alone = models.diffuse_image(model, cond, cond, vae, images[i], seed=seed, mask=masks[i], **settings)
            assert torch.allclose(together[i], alone, atol=1e-4)
        assert not torch.allclose(together[0], together[1], atol=1e-3)
        with pytest.raises(models.ModelCompatibilityError, match="1 seeds for 2 images"):
            models.diffuse_images(model, cond, cond, vae, images, seeds=[7], **settings)

    def test_views_with_their_own_prompts_share_a_call(self, tiny, monkeypatch, plugin_host):
        """The refiners' painter gives a batch one conditioning row per view (its camera's prompt): each view
        comes out as it does painted alone with its own prompt."""
        import nodes as host_nodes

        model, cond, vae, models = tiny
        refine_nodes = harness.plugin_module(plugin_host, "nodes.refine_nodes")
        grefine = harness.plugin_module(plugin_host, "gtex_core.refine")
        gcam = harness.plugin_module(plugin_host, "gtex_core.render.cameras")
        monkeypatch.setattr(vae.first_stage_model.regularization, "sample", False)
        clip = plugin_host.node_class_mappings["GTexTestTinyCheckpoint"]().load(0, "sd15")[1]
        (other,) = host_nodes.CLIPTextEncode().encode(clip, "a red barn at night")
        per_camera = [[torch.cat([cond[0][0], other[0][0]]), dict(cond[0][1])]]  # one prompt per camera
        cameras = gcam.make_camera_set([(0, 0), (0, 180)], 64, 64)
        prompts = refine_nodes._prompts_per_view(per_camera, cond, cameras, "test")
        settings = dict(seed=5, steps=2, cfg=5.0, denoise=1.0, control_net=None, control_strength=1.0,
                        control_uncond=True, eta=1.0, node="test", total=2, masked=False)
        monkeypatch.setattr(models, "fitting_batch", lambda *a, **k: 2)
        calls = []
        paint = refine_nodes.host_painter(model, vae, lambda idx: calls.append(list(idx)) or prompts(idx), **settings)
        g = torch.Generator().manual_seed(4)
        requests = [grefine.PaintRequest(i, cameras[i], torch.rand(64, 64, 3, generator=g),
                                         torch.ones(64, 64), torch.rand(64, 64, generator=g)) for i in range(2)]
        together = paint.paint_batch(requests)
        assert [c for c in calls if len(c) > 1] == [[0, 1]]  # one call for both views (and a look at each)
        for k, request in enumerate(requests):
            pos, neg = prompts([k])
            alone = models.diffuse_image(model, pos, neg, vae, request.image, seed=5 + k, hint=request.hint,
                                         steps=2, cfg=5.0, denoise=1.0, eta=1.0)
            assert torch.allclose(together[k], alone, atol=1e-4), k
        swapped = models.diffuse_image(model, prompts([1])[0], cond, vae, requests[0].image, seed=5,
                                       hint=requests[0].hint, steps=2, cfg=5.0, denoise=1.0, eta=1.0)
        assert not torch.allclose(together[0], swapped, atol=1e-3)  # the prompt matters

    def test_prompts_of_other_lengths_and_style_consistent_models_get_calls_of_their_own(self, tiny, monkeypatch,
                                                                                           plugin_host):
        """A batch never mixes token lengths (joint attention would see the repeated text), and a style-consistent
        MODEL paints one view per call (its views would attend to each other)."""
        import nodes as host_nodes

        model, cond, vae, models = tiny
        refine_nodes = harness.plugin_module(plugin_host, "nodes.refine_nodes")
        grefine = harness.plugin_module(plugin_host, "gtex_core.refine")
        style = harness.plugin_module(plugin_host, "nodes._style_patches")
        clip = plugin_host.node_class_mappings["GTexTestTinyCheckpoint"]().load(0, "sd15")[1]
        (long,) = host_nodes.CLIPTextEncode().encode(clip, "a red barn, " * 40)  # over 75 tokens: two chunks
        assert long[0][0].shape[1] > cond[0][0].shape[1]
        rows = {0: cond, 1: long, 2: cond}
        calls = []

        def prompts(indices):
            conds = [rows[i][0][0] for i in indices]
            assert len({c.shape[1] for c in conds}) == 1, f"views {indices} mix token lengths"
            calls.append(list(indices))
            return [[torch.cat(conds), dict(cond[0][1])]], cond

        monkeypatch.setattr(models, "fitting_batch", lambda *a, **k: 3)
        settings = dict(seed=5, steps=1, cfg=5.0, denoise=1.0, control_net=None, control_strength=1.0,
                        control_uncond=True, eta=1.0, node="test", total=3, masked=False)
        requests = [grefine.PaintRequest(i, None, torch.rand(64, 64, 3), torch.ones(64, 64), torch.rand(64, 64))
                    for i in (0, 2, 1)]
        paint = refine_nodes.host_painter(model, vae, prompts, **settings)
        assert paint.batch_limit((64, 64), 3) == 3
        assert len(paint.paint_batch(requests)) == 3
        assert [c for c in calls if len(c) > 1] == [[0, 2]]  # 0 and 2 together, 1 (longer) alone
        calls.clear()
        styled = refine_nodes.host_painter(style.patch_model(model), vae, prompts, **settings)
        assert style.is_cross_view_model(style.patch_model(model)) and not style.is_cross_view_model(model)
        assert styled.batch_limit((64, 64), 3) == 1
        styled.paint_batch([requests[0], requests[1]])
        assert all(len(c) == 1 for c in calls)

    def test_the_kept_reference_half_is_given_back_not_decoded(self, tiny, monkeypatch):
        """Inpainting's reference half (mask 0) comes back as it went in, and only the view half's latents are
        decoded (as an image of its own: the decoder's group norms and mid-block attention see that half only)."""
        model, cond, vae, models = tiny
        monkeypatch.setattr(vae.first_stage_model.regularization, "sample", False)
        g = torch.Generator().manual_seed(2)
        image = torch.rand(1, 64, 128, 3, generator=g)
        mask = torch.zeros(1, 64, 128)
        mask[:, 16:48, 80:112] = 1
        settings = dict(seeds=[3], steps=2, cfg=5.0, denoise=1.0, eta=1.0, masks=mask)
        decoded = []
        original = models.decode_views
        monkeypatch.setattr(models, "decode_views", lambda v, s: decoded.append(tuple(s.shape)) or original(v, s))
        whole = models.diffuse_images(model, cond, cond, vae, image, **settings)
        half = models.diffuse_images(model, cond, cond, vae, image, keep_left=64, **settings)
        assert decoded == [(1, 4, 8, 16), (1, 4, 8, 8)]  # the second decodes the view half only
        assert torch.equal(half[:, :, :64], image[:, :, :64])
        assert half.shape == whole.shape and bool(torch.isfinite(half).all())
        painted = mask[0] > 0
        assert float((half[0][painted] - image[0][painted]).abs().mean()) > 0.05  # the view half was painted
        with pytest.raises(models.ModelCompatibilityError, match="keep_left must be a multiple of 8"):
            models.diffuse_images(model, cond, cond, vae, image, keep_left=60, **settings)

    def test_batches_are_sized_from_the_free_memory(self, tiny, monkeypatch):
        import comfy.model_management as mm

        model, _, vae, models = tiny
        def need(batch):  # the host's estimates for a batch of 128 x 256 canvases with CFG
            return model.model.memory_required([2 * batch, 4, 16, 32]) + models.decode_memory(vae, (batch, 4, 16, 32))

        # the CPU: small latents batch up to CPU_CALL_LATENT_PIXELS a call (cond and uncond), large ones go alone
        assert models.CPU_CALL_LATENT_PIXELS == 8192
        assert models.fitting_batch(model, vae, 20, (128, 256), 7.5) == 8  # 8 x 2 x 16 x 32 latent pixels
        assert models.fitting_batch(model, vae, 20, (128, 256), 1.0) == 16  # no uncond at CFG 1
        assert models.fitting_batch(model, vae, 3, (64, 128), 7.5) == 3
        assert models.fitting_batch(model, vae, 6, (512, 1024), 7.5) == 1
        monkeypatch.setattr(mm, "get_free_memory", lambda *a, **k: need(2) * 0.99)  # and what the RAM holds
        assert models.fitting_batch(model, vae, 6, (128, 256), 7.5) == 1
        monkeypatch.setattr(models, "load_device", lambda m: torch.device("cuda", 0))  # a GPU's free memory
        monkeypatch.setattr(mm, "current_loaded_models", [])  # weights not loaded yet: they need room too
        for free, expected in ((need(6) * 1.01, 6), (need(3) * 1.01, 3), (need(2) * 0.99, 1), (0, 1)):
            monkeypatch.setattr(mm, "get_free_memory", lambda *a, free=free, **k: model.model_size() + free)
            assert models.fitting_batch(model, vae, 6, (128, 256), 7.5) == expected, free

    def test_the_host_painter_paints_a_batch_in_one_call_per_step(self, tiny, monkeypatch, plugin_host):
        model, cond, vae, models = tiny
        refine_nodes = harness.plugin_module(plugin_host, "nodes.refine_nodes")
        grefine = harness.plugin_module(plugin_host, "gtex_core.refine")
        gwork = harness.plugin_module(plugin_host, "gtex_core.support.model_work")
        monkeypatch.setattr(vae.first_stage_model.regularization, "sample", False)
        monkeypatch.setattr(models, "fitting_batch", lambda *a, **k: 2)  # what a GPU with room answers
        work = gwork.ModelWork()
        paint = refine_nodes.host_painter(model, vae, lambda i: (cond, cond), seed=5, steps=2, cfg=5.0, denoise=1.0,
                                          control_net=None, control_strength=1.0, control_uncond=True, eta=1.0,
                                          node="test", total=3, masked=True, work=work)
        g = torch.Generator().manual_seed(1)
        requests = [grefine.PaintRequest(i, None, torch.rand(64, 128, 3, generator=g),
                                         (torch.rand(64, 128, generator=g) > 0.5).float(), torch.rand(64, 128))
                    for i in range(3)]
        assert paint.batch_limit((64, 128), 3) == 2
        out = paint.paint_batch(requests)
        assert len(out) == 3 and out[0].shape == (64, 128, 3)
        assert work.calls == 2 * 2 and work.latent_pixels == 2 * 3 * 2 * 8 * 16  # batches of 2 and 1, 2 steps
        # seeds follow the order: the third view (seed 5 + 2) is what it is painted alone
        # (an inpainting canvas: its reference half, the left, comes back as it went in)
        alone = models.diffuse_image(model, cond, cond, vae, requests[2].image, seed=7, mask=requests[2].mask,
                                     hint=requests[2].hint, steps=2, cfg=5.0, denoise=1.0, eta=1.0, keep_left=64)
        assert torch.allclose(out[2], alone, atol=1e-4)
