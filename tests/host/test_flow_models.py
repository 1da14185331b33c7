"""Texture-space sampling and the refiners on flow-matching transformers (SD3's MMDiT, FLUX, Qwen-Image), with
tiny random-weight models built from the host's own classes (``headless/tiny_models/flow_models.py``). Qwen-Image's
latents have a time axis of one frame and its VAE is Wan 2.1's video VAE.

The March 2024 engine has no such classes: these tests run on today's host (v0.3.75, where a missing class fails)
and skip on older ones, saying so."""

from __future__ import annotations

import math

import host_features
import pytest
import torch

from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.nodes import _latents, _model_checks, _schedules

STEPS = 4
ARCHS = ("flux", "sd3", "qwen")


def _model_input(arch: str, batch: int, channels: int = 16) -> tuple:
    """The latent shape the transformer receives for 16² latents: Qwen-Image's with its one-frame time axis."""
    return (batch, channels, 1, 16, 16) if arch == "qwen" else (batch, channels, 16, 16)


@pytest.fixture(scope="module")
def flow_models(plugin_host):
    """The tiny flow-model builders (they import the host's classes: only once the host runs)."""
    from comfyui_genesistex.headless.tiny_models import flow_models

    return flow_models


@pytest.fixture(scope="module")
def built(plugin_host, flow_models):
    """arch -> (MODEL, VAE) for SD3, FLUX and Qwen-Image; skipped on hosts without the classes."""
    try:
        return {arch: (flow_models.build_flow_model(0, arch), flow_models.build_flow_vae(0, arch))
                for arch in flow_models.FLOW_ARCHS}
    except flow_models.FlowModelsUnavailable as exc:
        host_features.feature_missing(plugin_host.version, f"flow-model classes ({exc})")


@pytest.fixture(scope="module")
def scene(plugin_host, mesh_path):
    """spot in an xatlas layout, two cameras of 128² (16² latents: 8² transformer patches), the paper's c(t)."""
    nodes = plugin_host.node_class_mappings
    mesh = guv.xatlas_unwrap(gloading.load_mesh(str(mesh_path("spot.obj"))), guv.UnwrapOptions(texture_size=128))
    cameras = nodes["GTexCameraSet"]().build("custom", "0", "0, 180", "perspective", 50.0, 2.6, 2.2, 128, 128)[0]
    schedule = nodes["GTexDynamicAlignSchedule"]().build("paper", 0.0, 1.0, 0.3, 0.7, "", 20)[0]
    return mesh, cameras, schedule


def _recording(model, seen: list):
    """A clone of MODEL that records the sigma of every diffusion-model call."""
    m = model.clone()

    def wrapper(apply_model, args):
        seen.append(float(args["timestep"].reshape(-1)[0]))
        return apply_model(args["input"], args["timestep"], **args["c"])

    m.set_model_unet_function_wrapper(wrapper)
    return m


def _sample(plugin_host, model, vae, scene, cfg=1.0, eta=1.0, control_net=None):
    from comfyui_genesistex.headless.tiny_models import flow_models

    mesh, cameras, schedule = scene
    cond = flow_models.flow_conditioning(1)
    sampler = plugin_host.node_class_mappings["GTexTextureSpaceSampler"]()
    return sampler.sample(model, cond, flow_models.flow_conditioning(2), vae, mesh, cameras, schedule, 7, STEPS, cfg,
                          eta, 1.0, 0.0, 1.0, True, 0, 0, 128, 0.1, control_net=control_net)


def _shifted(shift: float, steps: int) -> list[float]:
    """The flow schedule the host's sigma grids give at t = 1 - k / steps: shift t / (1 + (shift - 1) t)."""
    return [shift * t / (1 + (shift - 1) * t) for t in (1 - k / steps for k in range(steps))]


def _flux_shifted(shift: float, steps: int) -> list[float]:
    """FLUX's time shift (mu = shift, sigma 1): e^mu / (e^mu + (1 / t - 1))."""
    return [math.exp(shift) / (math.exp(shift) + (1 / t - 1)) for t in (1 - k / steps for k in range(steps))]


@pytest.mark.parametrize("arch", ARCHS)
def test_the_sampler_runs_on_the_flow_schedule_from_pure_noise(plugin_host, built, scene, arch):
    model, vae = built[arch]
    seen: list[float] = []
    texture, coverage, views, hints, info = _sample(plugin_host, _recording(model, seen), vae, scene)
    assert texture.shape == (1, 128, 128, 3) and bool(torch.isfinite(texture).all())
    assert views.shape == (2, 128, 128, 3) and float(coverage.float().mean()) > 0.05
    expected = _shifted(3.0, STEPS) if arch == "sd3" else _flux_shifted(1.15, STEPS)  # Qwen-Image: FLUX's
    assert seen[0] == pytest.approx(1.0, abs=1e-6)  # pure noise first
    assert seen == pytest.approx(expected, abs=2e-3)  # one call per step at cfg 1, on the grid of the host


@pytest.mark.parametrize("arch, patch_node", [("sd3", "ModelSamplingSD3"), ("qwen", "ModelSamplingAuraFlow")])
def test_a_shift_patch_moves_the_schedule(plugin_host, built, scene, arch, patch_node):
    """Core ModelSamplingSD3 on SD3, and ModelSamplingAuraFlow on Qwen-Image (as its template uses it), with
    shift 1 and 3: the sampler follows the patched schedule."""
    model, vae = built[arch]
    patch = plugin_host.node_class_mappings[patch_node]()
    for shift in (1.0, 3.0):
        seen: list[float] = []
        patched = getattr(patch, patch.FUNCTION)(model, shift)[0]
        assert _schedules.noise_schedule(patched, "test").flow
        _sample(plugin_host, _recording(patched, seen), vae, scene)
        assert seen == pytest.approx(_shifted(shift, STEPS), abs=2e-3), shift


def test_cfg_batches_both_prompts_and_the_views(plugin_host, built, scene):
    model, vae = built["flux"]
    shapes: list[tuple] = []
    m = model.clone()

    def wrapper(apply_model, args):
        shapes.append(tuple(args["input"].shape))
        return apply_model(args["input"], args["timestep"], **args["c"])

    m.set_model_unet_function_wrapper(wrapper)
    _sample(plugin_host, m, vae, scene, cfg=3.5)
    assert shapes == [(4, 16, 16, 16)] * STEPS  # 2 views x (cond, uncond), 16 latent channels


def _refine(plugin_host, node_name, model, vae, scene, **inputs):
    """A refiner node with its defaults (2 steps, 128² views and texture) over the scene's cameras."""
    from comfyui_genesistex.headless.tiny_models import flow_models

    mesh, cameras, _ = scene
    refine = plugin_host.node_class_mappings[node_name]()
    spec = {**refine.INPUT_TYPES()["required"], **refine.INPUT_TYPES().get("optional", {})}

    def default(entry):
        options = entry[1] if len(entry) > 1 and isinstance(entry[1], dict) else {}
        return options.get("default", entry[0][0] if isinstance(entry[0], (list, tuple)) else None)

    kwargs = {k: default(v) for k, v in spec.items()}
    kwargs.update(model=model, positive=flow_models.flow_conditioning(1), negative=flow_models.flow_conditioning(2),
                  vae=vae, mesh=mesh, cameras=cameras, steps=2, view_size=128, texture_size=128, **inputs)
    return getattr(refine, refine.FUNCTION)(**{k: v for k, v in kwargs.items() if k in spec})


def _img2img(plugin_host, model, vae, scene, texture):
    return _refine(plugin_host, "GTexImg2ImgRefine", model, vae, scene, texture=texture)


@pytest.mark.parametrize("arch", ("sd3", "qwen"))
def test_the_refiners_run_on_a_flow_model(plugin_host, built, scene, arch):
    model, vae = built[arch]
    texture = _sample(plugin_host, model, vae, scene)[0]
    out = _img2img(plugin_host, model, vae, scene, texture)
    assert out[0].shape == texture.shape and bool(torch.isfinite(out[0]).all())
    assert float((out[0] - texture).abs().max()) > 1e-4  # the views were painted
    # inpainting (a mask per view, latent blending): half the texture marked blank, from the sampled views
    coverage = torch.zeros((1, 128, 128))
    coverage[:, :, :64] = 1
    inpainted = _refine(plugin_host, "GTexRefInpaint", model, vae, scene, texture=texture, coverage=coverage,
                        reference_cameras=scene[1], min_blank=0.0)
    assert inpainted[0].shape == texture.shape and bool(torch.isfinite(inpainted[0]).all())
    assert inpainted[-1].startswith("inpainted 2 of 2 views") and float((inpainted[0] - texture).abs().max()) > 1e-4


@pytest.mark.parametrize("arch", ARCHS)
def test_the_familys_depth_controlnet_gets_each_views_hint(plugin_host, built, scene, flow_models, arch):
    """FLUX's (InstantX layout), SD3.5's and Qwen-Image's (InstantX) ControlNets, as core's loaders build them:
    every view's depth hint, VAE-encoded (Qwen-Image's video VAE: each hint its own frame), reaches the
    ControlNet with that view's latent, for both prompts; the views change with it."""
    model, vae = built[arch]
    control = flow_models.build_flow_controlnet(0, arch)
    seen = []
    forward = control.control_model.forward

    def spy(x, *args, **kwargs):
        seen.append((tuple(x.shape), kwargs["hint"].detach().clone()))
        return forward(x, *args, **kwargs)

    control.control_model.forward = spy
    try:
        with_control = _sample(plugin_host, model, vae, scene, cfg=2.0, control_net=control)
    finally:
        control.control_model.forward = forward
    plain = _sample(plugin_host, model, vae, scene, cfg=2.0)
    assert len(seen) == STEPS and all(shape == _model_input(arch, 4) for shape, _ in seen)
    hint = seen[0][1]
    assert hint.shape[:2] == (4, 16) and hint.shape[-2:] == (16, 16)  # latents of the hints, per (prompt, view)
    assert torch.allclose(hint[0], hint[2]) and torch.allclose(hint[1], hint[3])  # cond and uncond: same view
    assert float((hint[0] - hint[1]).abs().max()) > 1e-3  # the two views' hints differ
    assert float((with_control[2] - plain[2]).abs().max()) > 1e-4


def test_a_flux_depth_model_reads_each_views_depth_latent(plugin_host, built, scene, flow_models):
    """FLUX.1-Depth's layout (twice the input channels): without a ControlNet, every view's depth hint is
    VAE-encoded and given as the control image beside that view's latent, in the sampler and the refiners."""
    model = flow_models.build_flow_model(0, "flux_depth")
    vae = built["flux"][1]
    assert _model_checks.reads_control_image(model) and not _model_checks.reads_control_image(built["flux"][0])
    # FLUX dev with a depth control LoRA: the host widens img_in only when it applies the patch, at sampling
    with_lora = built["flux"][0].clone()
    weight = with_lora.model.diffusion_model.img_in.weight
    with_lora.add_patches({"diffusion_model.img_in.weight": ("diff", (torch.zeros(weight.shape[0], 2 * weight.shape[1]),
                                                                      {"pad_weight": True}))}, 1.0)
    assert _model_checks.reads_control_image(with_lora)
    inputs = []
    forward = model.model.diffusion_model.forward

    def spy(x, *args, **kwargs):
        inputs.append(x.detach().clone())
        return forward(x, *args, **kwargs)

    model.model.diffusion_model.forward = spy
    try:
        texture, _, views, hints, _ = _sample(plugin_host, model, vae, scene)
        sampled = len(inputs)
        _img2img(plugin_host, model, vae, scene, texture)
    finally:
        model.model.diffusion_model.forward = forward
    assert len(inputs) > sampled and all(x.shape[1] == 32 for x in inputs)  # the refiners' views too
    inputs = inputs[:sampled]
    assert len(inputs) == STEPS and all(x.shape == (2, 32, 16, 16) for x in inputs)
    control = inputs[0][:, 16:]
    expected = model.model.process_latent_in(vae.encode(hints[..., :3]))
    assert torch.allclose(control, expected.to(control.dtype), atol=1e-4)  # each view's own depth, in order
    assert float((control[0] - control[1]).abs().max()) > 1e-3
    assert all(torch.equal(x[:, 16:], control) for x in inputs)  # the same control image at every step


def test_an_sd_controlnet_on_a_flow_model_is_refused(plugin_host, built):
    from comfyui_genesistex.headless.tiny_models import models as tiny

    model, _ = built["flux"]
    with pytest.raises(_model_checks.ModelCompatibilityError, match="UNet ControlNet.*flow-matching transformer"):
        _model_checks.check_control_net(model, tiny.build_controlnet(0, "sd15"), "GTexTextureSpaceSampler")


@pytest.mark.parametrize("arch", ARCHS)
def test_cross_view_attention_changes_the_views_and_leaves_the_model_as_it_was(plugin_host, built, scene, arch):
    """Style Consistency on a transformer: the joint attention's image tokens see every view's, so the sampled
    views change; the MODEL it was given samples bit for bit as before."""
    model, vae = built[arch]
    node = plugin_host.node_class_mappings["GTexStyleConsistency"]()
    before = _sample(plugin_host, model, vae, scene)[2]
    patched = getattr(node, node.FUNCTION)(model, True, False, "all_views", 4, False, False)[0]
    crossed = _sample(plugin_host, patched, vae, scene)[2]
    after = _sample(plugin_host, model, vae, scene)[2]
    assert torch.equal(before, after)  # the upstream model is untouched
    assert float((crossed - before).abs().max()) > 1e-3
    assert bool(torch.isfinite(crossed).all())


@pytest.mark.parametrize("arch", ("flux", "qwen"))
def test_the_override_reaches_every_joint_attention_with_the_image_tokens(plugin_host, built, scene, arch):
    """Both families put the text tokens first (Qwen-Image gives its absent mask by position)."""
    from comfyui_genesistex.gtex_core.diffusion import consistency as gcons

    model, vae = built[arch]
    node = plugin_host.node_class_mappings["GTexStyleConsistency"]()
    patched = getattr(node, node.FUNCTION)(model, True, False, "all_views", 4, False, False)[0]
    seen = []
    original = gcons.joint_cross_view_attention

    def spy(attention, q, k, v, num_views, image_tokens, scope, token_dim=1, out_token_dim=1, heads=1):
        seen.append((num_views, image_tokens, q.shape[token_dim], tuple(scope.shape), heads))
        return original(attention, q, k, v, num_views, image_tokens, scope, token_dim, out_token_dim, heads)

    plugin = __import__(type(node).__module__.rsplit(".", 1)[0] + "._style_patches", fromlist=["gcons"])
    plugin.gcons.joint_cross_view_attention = spy
    try:
        _sample(plugin_host, patched, vae, scene)
    finally:
        plugin.gcons.joint_cross_view_attention = original
    # two blocks per step (FLUX: one double, one single); 2 views, 8 x 8 image tokens after 8 text tokens
    assert seen == [(2, 64, 72, (2, 2), 2)] * (2 * STEPS)


def test_qwen_images_video_vae_encodes_and_decodes_each_view_as_its_own_frame(plugin_host, built):
    """A video VAE reads a batch as one clip's frames: the views are encoded one frame each, and a view's latent
    does not depend on the other views (as a clip's later frames would)."""
    _, vae = built["qwen"]
    g = torch.Generator().manual_seed(3)
    images = torch.rand((3, 64, 64, 3), generator=g)
    latents = _latents.encode_images(vae, images)
    assert latents.shape == (3, 16, 8, 8)
    alone = _latents.encode_images(vae, images[2:3])
    assert torch.allclose(latents[2:3], alone, atol=1e-5)
    decoded = _latents.decode_views(vae, latents)
    assert decoded.shape == (3, 64, 64, 3) and bool(torch.isfinite(decoded).all())
    assert torch.allclose(_latents.decode_views(vae, latents[1:2]), decoded[1:2], atol=1e-5)


def test_a_vae_of_another_latent_layout_is_refused_before_sampling(plugin_host, built, scene):
    qwen, wan_vae = built["qwen"]
    flux, flux_vae = built["flux"]
    # the node's own copy of the error class (the plugin is loaded as a custom node package)
    with pytest.raises(Exception, match="makes 16-channel image latents; the MODEL QwenImage takes 16-channel "
                                        "latents with a time axis") as refused:
        _sample(plugin_host, qwen, flux_vae, scene)
    assert type(refused.value).__name__ == "ModelCompatibilityError"
    with pytest.raises(Exception, match="with a time axis; the MODEL Flux takes 16-channel image latents"):
        _sample(plugin_host, flux, wan_vae, scene)


def test_the_cross_view_decoder_of_qwen_images_vae_joins_the_views(plugin_host, built):
    """Style Consistency's VAE decoder on Wan 2.1's VAE: its mid-block attention spans the views (it has no group
    norms: RMS norms are per pixel); the VAE it was given decodes as before."""
    _, vae = built["qwen"]
    node = plugin_host.node_class_mappings["GTexStyleConsistency"]()
    model = built["qwen"][0]
    patched_vae = getattr(node, node.FUNCTION)(model, False, False, "all_views", 4, True, False, vae=vae)[1]
    latents = torch.randn((2, 16, 8, 8), generator=torch.Generator().manual_seed(4))
    plain = _latents.decode_views(vae, latents)
    joined = _latents.decode_views(patched_vae, latents)
    assert float((joined - plain).abs().max()) > 1e-4
    assert torch.equal(_latents.decode_views(vae, latents), plain)


def test_qwen_images_model_patch_control_reads_each_views_depth(plugin_host, built, scene, flow_models):
    """core QwenImageDiffsynthControlnet (the block-wise model patch) holds one control image: the sampler gives
    it each view's depth hint instead (encoded one frame each), for both prompts of every step; the views change
    with it, and the MODEL given samples as before. A patch with a mask (its inpainting variant) is refused."""
    from comfy_extras import nodes_model_patch

    model, vae = built["qwen"]
    model_patch = flow_models.build_qwen_model_patch(0)
    node = nodes_model_patch.QwenImageDiffsynthControlnet()
    with torch.inference_mode():  # as the executor runs nodes
        patched = node.diffsynth_controlnet(model, model_patch, vae, torch.rand((1, 64, 64, 3)), 1.0)[0]
        masked = node.diffsynth_controlnet(model, model_patch, vae, torch.rand((1, 64, 64, 3)), 1.0,
                                           mask=torch.ones((1, 64, 64)))[0]
    seen = []
    control_block = model_patch.model.control_block

    def spy(img, conditioning, block_id):
        seen.append((img.shape[0], conditioning.detach().clone()))
        return control_block(img, conditioning, block_id)

    model_patch.model.control_block = spy
    try:
        texture, _, views, hints, _ = _sample(plugin_host, patched, vae, scene, cfg=2.0)
        sampled = list(seen)
        _img2img(plugin_host, patched, vae, scene, texture)  # the refiners: each view's own hint too
    finally:
        model_patch.model.control_block = control_block
    refined, seen = seen[len(sampled):], sampled
    assert refined and all(batch == c.shape[0] for batch, c in refined)
    plain = _sample(plugin_host, model, vae, scene, cfg=2.0)[2]
    assert len(seen) == 2 * STEPS  # two blocks per step
    batch, conditioning = seen[0]
    assert batch == 4 and conditioning.shape[0] == 4  # 2 views x (cond, uncond)
    per_view = model_patch.model.process_input_latent_image(
        torch.cat([vae.encode(hints[i:i + 1, ..., :3]) for i in range(2)]))
    assert torch.allclose(conditioning[:2], per_view, atol=1e-4) and torch.allclose(conditioning[2:], per_view,
                                                                                     atol=1e-4)
    assert float((conditioning[0] - conditioning[1]).abs().max()) > 1e-3  # each view its own depth
    assert float((views - plain).abs().max()) > 1e-4
    assert torch.equal(_sample(plugin_host, model, vae, scene, cfg=2.0)[2], plain)
    with pytest.raises(Exception, match="model-patch control .*has a mask"):
        _sample(plugin_host, masked, vae, scene)
