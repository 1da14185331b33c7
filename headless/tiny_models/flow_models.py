"""Tiny random-weight flow-matching transformers (SD3's MMDiT, FLUX, Qwen-Image), built from the host's own classes.

``build_flow_model`` returns what the host's loader would for a checkpoint of that family: a ``ModelPatcher``
around ``model_base.SD3`` / ``model_base.Flux`` / ``model_base.QwenImage`` (CONST sampling on
``ModelSamplingDiscreteFlow`` with SD3's shift 3, or ``ModelSamplingFlux``) with a two-block transformer of 64-128
channels and 16-channel latents (Qwen-Image's with a time axis of one frame, Wan 2.1's latent format);
``build_flow_vae`` the family's VAE: a 16-channel ``AutoencoderKL``, or for Qwen-Image the host's Wan 2.1 video VAE
at a tiny width; ``flow_conditioning`` the text conditioning the family's
encoders would give (token embeddings and a pooled vector, in the tiny models' widths) for tests that need no
tokenizer. The transformers read the tiny CLIP's width (its tokens and pooled output), so the tiny-model loader
nodes give graphs the tiny CLIP with them (``GTexTestTinyCheckpoint`` arch "sd3" / "flux"). Hosts older than the
families (the March 2024 engine) have no such classes: the builders raise :class:`FlowModelsUnavailable`, which
tests turn into a skip.
"""

from __future__ import annotations

import math

import comfy.model_management
import comfy.model_patcher
import comfy.supported_models
import torch

from .models import CLIP_HIDDEN, _tensor_seed, build_vae, fill_parameters, patched_model

#: The families built here and the host's supported-model class of each ("flux_depth": FLUX.1-Depth's layout, a
#: control image's latent beside the noisy one: twice the input channels).
FLOW_ARCHS = {"sd3": "SD3", "flux": "Flux", "flux_depth": "Flux", "qwen": "QwenImage"}
#: Width of the text conditioning (tokens and pooled vector): the tiny CLIP's, so graphs encode prompts with it.
TEXT_WIDTH = CLIP_HIDDEN
LATENT_CHANNELS = 16


class FlowModelsUnavailable(RuntimeError):
    """The host has no classes for the flow-matching family (ComfyUI before mid 2024)."""


def _config(arch: str):
    if arch not in FLOW_ARCHS:
        raise ValueError(f"unknown tiny flow model arch {arch!r}; expected one of {sorted(FLOW_ARCHS)}")
    cls = getattr(comfy.supported_models, FLOW_ARCHS[arch], None)
    if cls is None:
        raise FlowModelsUnavailable(f"this ComfyUI has no {FLOW_ARCHS[arch]} model class (added in mid 2024)")
    if arch == "sd3":  # MMDiT: 64 channels per block of depth (2 blocks, 128 wide, 2 heads)
        unet = {"in_channels": LATENT_CHANNELS, "out_channels": LATENT_CHANNELS, "patch_size": 2, "depth": 2,
                "adm_in_channels": TEXT_WIDTH, "pos_embed_max_size": 32, "num_patches": 32 * 32,
                "pos_embed_scaling_factor": None, "qk_norm": None, "x_block_self_attn_layers": [],
                "context_size": TEXT_WIDTH,
                "context_embedder_config": {"target": "torch.nn.Linear",
                                            "params": {"in_features": TEXT_WIDTH, "out_features": 128}}}
    elif arch == "qwen":  # two joint blocks, 64 wide, 2 heads of 32 (RoPE axes 8 + 12 + 12); 2x2 patches
        unet = {"image_model": "qwen_image", "in_channels": 4 * LATENT_CHANNELS, "out_channels": LATENT_CHANNELS,
                "patch_size": 2, "num_layers": 2, "attention_head_dim": 32, "num_attention_heads": 2,
                "joint_attention_dim": TEXT_WIDTH, "axes_dims_rope": (8, 12, 12)}
    else:  # one double and one single stream block, 64 wide, 2 heads of 32 (RoPE axes 8 + 12 + 12)
        inputs = 2 * LATENT_CHANNELS if arch == "flux_depth" else LATENT_CHANNELS
        unet = {"image_model": "flux", "in_channels": inputs, "out_channels": LATENT_CHANNELS,
                "patch_size": 2, "vec_in_dim": TEXT_WIDTH, "context_in_dim": TEXT_WIDTH, "hidden_size": 64,
                "mlp_ratio": 4.0, "num_heads": 2, "depth": 1, "depth_single_blocks": 1, "axes_dim": [8, 12, 12],
                "theta": 10000, "qkv_bias": True, "guidance_embed": False}
    config = cls(unet)
    config.set_inference_dtype(torch.float32, None)
    return config


def _fill_buffers(module: torch.nn.Module, seed: int) -> None:
    """Fill every floating buffer like a bias: MMDiT's pos_embed is left uninitialised for a checkpoint to fill,
    and would otherwise hold whatever the memory held (NaN, or finite values that overflow later)."""
    for name, buffer in module.named_buffers():
        if buffer.is_floating_point():
            gen = torch.Generator().manual_seed(_tensor_seed(seed, name))
            buffer.copy_(0.05 * torch.randn(buffer.shape, generator=gen))


def build_flow_model(seed: int = 0, arch: str = "sd3"):
    """MODEL: a ModelPatcher around the host's SD3 / Flux model with a tiny transformer."""
    return patched_model(_config(arch), seed, prepare=lambda dm: _fill_buffers(dm, seed))


def build_flow_controlnet(seed: int = 0, arch: str = "sd3"):
    """CONTROL_NET: the family's ControlNet as core's loaders build one from a file (SD3.5's MMDiT ControlNet,
    FLUX's InstantX/union layout, Qwen-Image's InstantX ControlNet: the hint is VAE-encoded, 16 latent channels),
    on the tiny transformer's config."""
    import comfy.cldm.mmdit
    import comfy.controlnet
    import comfy.latent_formats
    import comfy.ldm.flux.controlnet
    import comfy.ops

    config = {k: v for k, v in _config(arch).unet_config.items() if k not in ("dtype", "device", "operations")}
    mm = comfy.model_management
    common = {"dtype": torch.float32, "device": mm.unet_offload_device(), "operations": comfy.ops.disable_weight_init}
    with torch.no_grad():
        if arch == "sd3":
            control_model = comfy.cldm.mmdit.ControlNet(num_blocks=1, control_latent_channels=LATENT_CHANNELS,
                                                        **common, **config)
            latent_format = comfy.latent_formats.SD3()
            latent_format.shift_factor = 0  # as core's SD3 ControlNet loader sets it
            extra = {}
        elif arch == "qwen":
            import comfy.ldm.qwen_image.controlnet

            config.pop("image_model", None)
            control_model = comfy.ldm.qwen_image.controlnet.QwenImageControlNetModel(**common, **config)
            latent_format = comfy.latent_formats.Wan21()
            extra = {"extra_conds": []}
        else:
            config.pop("image_model", None)
            control_model = comfy.ldm.flux.controlnet.ControlNetFlux(
                latent_input=True, num_union_modes=0, control_latent_channels=LATENT_CHANNELS, **common, **config)
            latent_format = comfy.latent_formats.Flux()
            extra = {"extra_conds": ["y", "guidance"]}
        _fill_buffers(control_model, seed)
        fill_parameters(control_model, seed)
    return comfy.controlnet.ControlNet(control_model, compression_ratio=1, latent_format=latent_format,
                                       load_device=mm.get_torch_device(), manual_cast_dtype=None, **extra)


def build_flow_vae(seed: int = 0, arch: str = "sd3"):
    """VAE: a 16-channel AutoencoderKL (three downsamples), as SD3's and FLUX's VAEs have; for ``arch`` "qwen"
    :func:`build_wan_vae`."""
    if arch == "qwen":
        return build_wan_vae(seed)
    return build_vae(seed, channels=LATENT_CHANNELS)


def build_wan_vae(seed: int = 0):
    """VAE: Qwen-Image's VAE (Wan 2.1's video VAE: causal 3-D convolutions, RMS norms, a single-head mid-block
    attention, 16 latent channels with a time axis, x8 spatially) as the host's ``comfy.sd.VAE`` sets one up from
    a file: its ratios, latent dimensions and memory estimates (comfy/sd.py), at width 8 instead of 96."""
    try:
        import comfy.ldm.wan.vae as wan
    except ImportError as exc:
        raise FlowModelsUnavailable(f"this ComfyUI has no Wan 2.1 VAE class (added in 2025): {exc}") from None

    mm = comfy.model_management
    vae = build_vae(seed, lite=True, channels=LATENT_CHANNELS)  # the host's VAE object; its model replaced below
    with torch.no_grad():
        first = wan.WanVAE(dim=8, z_dim=LATENT_CHANNELS, dim_mult=[1, 2, 4, 4], num_res_blocks=1, attn_scales=[],
                           temperal_downsample=[False, True, True]).eval()
        fill_parameters(first, seed)
    vae.first_stage_model = first.to(vae.vae_dtype)
    vae.patcher = comfy.model_patcher.ModelPatcher(first, load_device=vae.device,
                                                   offload_device=mm.vae_offload_device())
    vae.latent_dim, vae.latent_channels = 3, LATENT_CHANNELS
    vae.upscale_ratio = (lambda a: max(0, a * 4 - 3), 8, 8)
    vae.upscale_index_formula = (4, 8, 8)
    vae.downscale_ratio = (lambda a: max(0, math.floor((a + 3) / 4)), 8, 8)
    vae.downscale_index_formula = (4, 8, 8)
    vae.working_dtypes = [torch.bfloat16, torch.float16, torch.float32]
    vae.memory_used_encode = lambda shape, dtype: 6000 * shape[3] * shape[4] * mm.dtype_size(dtype)
    vae.memory_used_decode = lambda shape, dtype: 7000 * shape[3] * shape[4] * (8 * 8) * mm.dtype_size(dtype)
    return vae


def flow_conditioning(seed: int = 0, tokens: int = 8):
    """CONDITIONING as the family's text encoders give it: (1, tokens, TEXT_WIDTH) embeddings and a pooled
    (1, TEXT_WIDTH) vector."""
    g = torch.Generator().manual_seed(int(seed))
    return [[torch.randn((1, tokens, TEXT_WIDTH), generator=g),
             {"pooled_output": torch.randn((1, TEXT_WIDTH), generator=g)}]]


def build_qwen_model_patch(seed: int = 0):
    """MODEL_PATCH: Qwen-Image's block-wise (DiffSynth) control as core ModelPatchLoader gives one, sized for the
    tiny Qwen-Image transformer (64 wide, 2 blocks)."""
    import comfy.ops

    try:
        from comfy_extras import nodes_model_patch
    except ImportError as exc:
        raise FlowModelsUnavailable(f"this ComfyUI has no model patches (added in 2025): {exc}") from None
    mm = comfy.model_management
    with torch.no_grad():
        block_wise = nodes_model_patch.QwenImageBlockWiseControlNet(
            num_layers=2, in_dim=4 * LATENT_CHANNELS, dim=64, dtype=torch.float32,
            operations=comfy.ops.disable_weight_init)
        fill_parameters(block_wise, seed)
    return comfy.model_patcher.ModelPatcher(block_wise, load_device=mm.get_torch_device(),
                                            offload_device=mm.unet_offload_device())
