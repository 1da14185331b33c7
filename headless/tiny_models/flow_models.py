"""Tiny random-weight flow-matching transformers (SD3's MMDiT, FLUX), built from the host's own classes.

``build_flow_model`` returns what the host's loader would for a checkpoint of that family: a ``ModelPatcher``
around ``model_base.SD3`` / ``model_base.Flux`` (CONST sampling on ``ModelSamplingDiscreteFlow`` with SD3's shift
3, or ``ModelSamplingFlux``) with a two-block transformer of 64-128 channels and 16-channel latents;
``build_flow_vae`` a 16-channel ``AutoencoderKL``; ``flow_conditioning`` the text conditioning the family's
encoders would give (token embeddings and a pooled vector, in the tiny models' widths) for tests that need no
tokenizer. The transformers read the tiny CLIP's width (its tokens and pooled output), so the tiny-model loader
nodes give graphs the tiny CLIP with them (``GTexTestTinyCheckpoint`` arch "sd3" / "flux"). Hosts older than the
families (the March 2024 engine) have no such classes: the builders raise :class:`FlowModelsUnavailable`, which
tests turn into a skip.
"""

from __future__ import annotations

import comfy.model_management
import comfy.supported_models
import torch

from .models import CLIP_HIDDEN, _tensor_seed, build_vae, fill_parameters, patched_model

#: The families built here and the host's supported-model class of each ("flux_depth": FLUX.1-Depth's layout, a
#: control image's latent beside the noisy one: twice the input channels).
FLOW_ARCHS = {"sd3": "SD3", "flux": "Flux", "flux_depth": "Flux"}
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
    FLUX's InstantX/union layout: the hint is VAE-encoded, 16 latent channels), on the tiny transformer's
    config."""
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


def build_flow_vae(seed: int = 0):
    """VAE: a 16-channel AutoencoderKL (three downsamples), as SD3's and FLUX's VAEs have."""
    return build_vae(seed, channels=LATENT_CHANNELS)


def flow_conditioning(seed: int = 0, tokens: int = 8):
    """CONDITIONING as the family's text encoders give it: (1, tokens, TEXT_WIDTH) embeddings and a pooled
    (1, TEXT_WIDTH) vector."""
    g = torch.Generator().manual_seed(int(seed))
    return [[torch.randn((1, tokens, TEXT_WIDTH), generator=g),
             {"pooled_output": torch.randn((1, TEXT_WIDTH), generator=g)}]]
