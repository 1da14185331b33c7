"""The tiny random-weight Stable Diffusion models, built from the host's OWN classes (no files, no downloads).

Each builder returns what the host's own loader would: ``build_model`` a ``ModelPatcher`` around
``model_base.BaseModel``/``SDXL`` with a tiny UNet config (``comfy.supported_models.SD15``/``SDXL``, eps,
``ModelSamplingDiscrete``); ``build_clip`` a ``comfy.sd.CLIP`` around ``SD1ClipModel`` with a 2-layer, 64-wide
text model (real SD1 tokenizer, 77 tokens); ``build_vae`` a ``comfy.sd.VAE`` with a 32-channel ``AutoencoderKL``
(three downsamples, 4 latent channels); ``build_controlnet`` a ``comfy.controlnet.ControlNet`` around cldm's
ControlNet with the UNet's config (3-channel hint). So graphs exercise the real engine code paths in about a second
on a CPU. Every parameter is filled deterministically from ``seed`` (ComfyUI builds layers with skip-init ops, so
unfilled memory would be garbage or NaN); each tensor's values depend only on (seed, tensor name), so the
ControlNet's copy of the UNet encoder starts equal to the UNet's, as real ControlNets do. ``arch="sdxl"`` gives an
SDXL-architecture UNet (linear transformers, ``adm_in_channels`` = pooled text + 6 size embeddings) with the same
plain tiny CLIP, not SDXL's two-encoder text stack. The node classes that return these are in :mod:`.nodes`.
"""

from __future__ import annotations

import json
import os
import tempfile
import zlib

import comfy.cldm.cldm
import comfy.controlnet
import comfy.model_management
import comfy.model_patcher
import comfy.ops
import comfy.sd
import comfy.sd1_clip
import comfy.supported_models
import comfy.supported_models_base
import torch
from comfy.ldm.models.autoencoder import AutoencoderKL

ARCHS = ("sd15", "sdxl", "sd15_inpaint", "sd15_lite", "sdxl_lite")

#: Tiny CLIP text model (same vocabulary/positions as SD1's CLIP-L).
CLIP_HIDDEN = 64
CLIP_CONFIG = {
    "architectures": ["CLIPTextModel"],
    "attention_dropout": 0.0,
    "bos_token_id": 49406,
    "dropout": 0.0,
    "eos_token_id": 49407,
    "hidden_act": "quick_gelu",
    "hidden_size": CLIP_HIDDEN,
    "initializer_factor": 1.0,
    "initializer_range": 0.02,
    "intermediate_size": 2 * CLIP_HIDDEN,
    "layer_norm_eps": 1e-05,
    "max_position_embeddings": 77,
    "model_type": "clip_text_model",
    "num_attention_heads": 2,
    "num_hidden_layers": 2,
    "pad_token_id": 1,
    "projection_dim": CLIP_HIDDEN,
    "torch_dtype": "float32",
    "vocab_size": 49408,
}

#: SD1.5 layout (4 levels, attention on the first three, 3 UNet downsamples),
#: one res block per level, 32/64/64/64 channels, context = tiny CLIP width.
SD15_UNET = {
    "use_checkpoint": False, "image_size": 32, "out_channels": 4, "use_spatial_transformer": True,
    "legacy": False, "adm_in_channels": None, "in_channels": 4, "model_channels": 32,
    "num_res_blocks": [1, 1, 1, 1], "transformer_depth": [1, 1, 1, 0], "channel_mult": [1, 2, 2, 2],
    "transformer_depth_middle": 1, "use_linear_in_transformer": False, "context_dim": CLIP_HIDDEN,
    "transformer_depth_output": [1, 1, 1, 1, 1, 1, 0, 0],
    "use_temporal_attention": False, "use_temporal_resblock": False,
}
#: "lite": attention only on the deepest level (and the middle block), for graphs at full view sizes (512/1024):
#: cross-view attention over 4 views of 64x64 latents at the top level would cost minutes per step on a CPU.
SD15_LITE_UNET = dict(SD15_UNET, transformer_depth=[0, 0, 1, 0], transformer_depth_output=[0, 0, 0, 0, 1, 1, 0, 0])

#: SD1.5 itself uses 8 heads (head width = channels / 8).
SD15_HEADS = {"num_heads": 8, "num_head_channels": -1}

#: SDXL layout (3 levels, no attention on the first, linear transformers,
#: class-conditional "sequential" y of pooled text + 6 x 256 size embeddings).
SDXL_UNET = {
    "use_checkpoint": False, "image_size": 32, "out_channels": 4, "use_spatial_transformer": True,
    "legacy": False, "num_classes": "sequential", "adm_in_channels": CLIP_HIDDEN + 6 * 256,
    "in_channels": 4, "model_channels": 32, "num_res_blocks": [1, 1, 1], "transformer_depth": [0, 1, 1],
    "channel_mult": [1, 2, 2], "transformer_depth_middle": 1, "use_linear_in_transformer": True,
    "context_dim": CLIP_HIDDEN, "transformer_depth_output": [0, 0, 1, 1, 1, 1],
    "use_temporal_attention": False, "use_temporal_resblock": False,
}
SDXL_LITE_UNET = dict(SDXL_UNET, transformer_depth=[0, 0, 1], transformer_depth_output=[0, 0, 0, 0, 1, 1])
#: SDXL uses 64-wide heads; 32 here so the 32-channel level still has a head.
SDXL_HEADS = {"num_heads": -1, "num_head_channels": 32}

#: AutoencoderKL: three downsamples (len(ch_mult) - 1), 4 latent channels.
VAE_DDCONFIG = {
    "double_z": True, "z_channels": 4, "resolution": 64, "in_channels": 3, "out_ch": 3, "ch": 32,
    "ch_mult": [1, 2, 2, 2], "num_res_blocks": 1, "attn_resolutions": [], "dropout": 0.0,
}
VAE_EMBED_DIM = 4
#: "lite" VAE for full-size views: 32 channels at every level and no encoder res blocks (the decoder keeps one per
#: level), about 6x cheaper at 512x1024 than VAE_DDCONFIG; still three downsamples.
VAE_LITE_DDCONFIG = dict(VAE_DDCONFIG, ch_mult=[1, 1, 1, 1], num_res_blocks=0)


# ---------------------------------------------------------------------------- weights


def _tensor_seed(seed: int, name: str) -> int:
    return (int(seed) * 1_000_003 + zlib.crc32(name.encode())) % (2**63 - 1)


@torch.no_grad()
def fill_parameters(module: torch.nn.Module, seed: int) -> None:
    """Overwrite every parameter of ``module`` with deterministic values.

    Matrices/kernels get N(0, 1/fan_in), 1-D ``weight``s (norm scales) get
    1 + N(0, 0.1^2), biases and everything else N(0, 0.05^2). Values depend
    only on (seed, parameter name). Raises if any parameter or floating
    buffer is not finite afterwards.
    """
    for name, param in module.named_parameters():
        gen = torch.Generator(device="cpu").manual_seed(_tensor_seed(seed, name))
        values = torch.randn(param.shape, generator=gen, dtype=torch.float32)
        if param.ndim >= 2:
            values *= param[0].numel() ** -0.5
        elif param.ndim == 1 and name.endswith("weight"):
            values = 1.0 + 0.1 * values
        else:
            values *= 0.05
        param.copy_(values.to(device=param.device, dtype=param.dtype))
    for name, tensor in list(module.named_parameters()) + list(module.named_buffers()):
        if tensor.is_floating_point() and not torch.isfinite(tensor).all():
            raise RuntimeError(f"tiny model tensor {name} is not finite after initialisation")


# ---------------------------------------------------------------------------- builders


def _model_config(arch: str):
    """The host's supported-model config for ``arch`` with the tiny UNet config."""
    if arch == "sd15":
        unet, heads, cls = SD15_UNET, SD15_HEADS, comfy.supported_models.SD15
    elif arch == "sd15_inpaint":  # inpainting checkpoint layout: latent + mask + masked-image latent = 9 channels
        unet, heads, cls = dict(SD15_UNET, in_channels=9), SD15_HEADS, comfy.supported_models.SD15
    elif arch == "sdxl":
        unet, heads, cls = SDXL_UNET, SDXL_HEADS, comfy.supported_models.SDXL
    elif arch == "sd15_lite":
        unet, heads, cls = SD15_LITE_UNET, SD15_HEADS, comfy.supported_models.SD15
    elif arch == "sdxl_lite":
        unet, heads, cls = SDXL_LITE_UNET, SDXL_HEADS, comfy.supported_models.SDXL
    else:
        raise ValueError(f"unknown tiny model arch {arch!r}; expected one of {ARCHS}")
    config = cls(dict(unet))  # March 2024's BASE keeps (and edits) the dict it gets
    config.unet_config.update(heads)  # after the class's own unet_extra_config
    # the host's own precision choice, as its checkpoint loader makes it (fp32 on a CPU unless --bf16-unet etc.)
    dtype, cast = precision(config)
    config.set_inference_dtype(dtype, cast)
    return config


def precision(config=None) -> tuple[torch.dtype, torch.dtype | None]:
    """(weight dtype, manual-cast dtype or None) the host's loaders pick for a UNet/ControlNet on its device:
    ``model_management.unet_dtype`` and ``unet_manual_cast`` (a CPU computes bf16/fp16 weights in fp32)."""
    mm = comfy.model_management
    supported = getattr(config, "supported_inference_dtypes", None)
    dtype = mm.unet_dtype() if supported is None else mm.unet_dtype(supported_dtypes=supported)
    if supported is None:
        return dtype, mm.unet_manual_cast(dtype, mm.get_torch_device())
    return dtype, mm.unet_manual_cast(dtype, mm.get_torch_device(), supported)


def patched_model(config, seed: int, prepare=None):
    """MODEL: a ModelPatcher around ``config``'s model with its diffusion model's parameters filled from ``seed``
    (``prepare(diffusion_model)`` first, for what a family leaves uninitialised)."""
    mm = comfy.model_management
    with torch.no_grad():
        model = config.get_model({}, "")
        if prepare is not None:
            prepare(model.diffusion_model)
        fill_parameters(model.diffusion_model, seed)
    return comfy.model_patcher.ModelPatcher(model, load_device=mm.get_torch_device(),
                                            offload_device=mm.unet_offload_device())


def build_model(seed: int = 0, arch: str = "sd15"):
    """MODEL: a ModelPatcher around the host's BaseModel/SDXL with a tiny UNet."""
    return patched_model(_model_config(arch), seed)


_CLIP_CONFIG_PATH: str | None = None


def _clip_config_path() -> str:
    """A JSON file with CLIP_CONFIG (March 2024's SDClipModel only takes a path)."""
    global _CLIP_CONFIG_PATH
    if _CLIP_CONFIG_PATH is None or not os.path.isfile(_CLIP_CONFIG_PATH):
        fd, path = tempfile.mkstemp(prefix="gtex_tiny_clip_", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(CLIP_CONFIG, f)
        _CLIP_CONFIG_PATH = path
    return _CLIP_CONFIG_PATH


class TinyCLIPTextEncoder(comfy.sd1_clip.SDClipModel):
    """The host's SDClipModel with the tiny text-model config."""

    def __init__(self, *args, **kwargs):
        kwargs["textmodel_json_config"] = _clip_config_path()
        super().__init__(*args, **kwargs)


class TinySD1ClipModel(comfy.sd1_clip.SD1ClipModel):
    """SD1ClipModel ("clip_l") using TinyCLIPTextEncoder, weights filled from ``gtex_seed``."""

    def __init__(self, device="cpu", dtype=None, gtex_seed=0, **kwargs):
        kwargs["clip_model"] = TinyCLIPTextEncoder
        with torch.no_grad():
            super().__init__(device=device, dtype=dtype, **kwargs)
            fill_parameters(self, gtex_seed)


def build_clip(seed: int = 0):
    """CLIP: comfy.sd.CLIP with the real SD1 tokenizer and a tiny text encoder."""
    target = comfy.supported_models_base.ClipTarget(comfy.sd1_clip.SD1Tokenizer, TinySD1ClipModel)
    target.params["gtex_seed"] = seed
    with torch.no_grad():
        return comfy.sd.CLIP(target=target, embedding_directory=None)


def build_vae(seed: int = 0, lite: bool = False, channels: int = VAE_EMBED_DIM):
    """VAE: comfy.sd.VAE built from a config and a (filled) tiny AutoencoderKL state dict; ``channels``: latent
    channels (4 for SD, 16 for the flow transformers' VAEs)."""
    ddconfig = dict(VAE_LITE_DDCONFIG if lite else VAE_DDCONFIG, z_channels=channels)
    config = {"params": {"embed_dim": channels, "ddconfig": dict(ddconfig)}}
    with torch.no_grad():
        source = AutoencoderKL(embed_dim=channels, ddconfig=dict(ddconfig))
        fill_parameters(source, seed)
        state_dict = {k: v.detach().clone() for k, v in source.state_dict().items()}
        del source
        vae = comfy.sd.VAE(sd=state_dict, config=config)
    vae.latent_channels = channels  # what the host's detection sets for such a VAE loaded from a file
    return vae


def _lite_hint_block(control_model, model_channels: int, ops, dtype):
    """A cheap stand-in for cldm's hint encoder (16/16/32/32/96/96/256 channels at full image resolution, run on
    every step: about 40 GFLOP per step for a 1024x2048 inpainting view): three stride-2 convolutions to the latent
    grid, in the host's own TimestepEmbedSequential, so the ControlNet's interface and data flow are unchanged."""
    seq = type(control_model.input_hint_block)
    return seq(ops.Conv2d(3, 16, 3, padding=1, stride=2, dtype=dtype), torch.nn.SiLU(),
               ops.Conv2d(16, 32, 3, padding=1, stride=2, dtype=dtype), torch.nn.SiLU(),
               ops.Conv2d(32, 32, 3, padding=1, stride=2, dtype=dtype), torch.nn.SiLU(),
               ops.Conv2d(32, model_channels, 3, padding=1, dtype=dtype))


def build_controlnet(seed: int = 0, arch: str = "sd15"):
    """CONTROL_NET: the host's cldm ControlNet with the tiny UNet's config (3-channel hint)."""
    mm = comfy.model_management
    cfg = dict(_model_config(arch).unet_config)
    cfg.pop("out_channels", None)
    cfg["in_channels"] = 4  # ControlNets see the plain latent, also beside inpainting checkpoints
    cfg["hint_channels"] = 3
    dtype, cast = precision()
    cfg["operations"] = comfy.ops.manual_cast if cast is not None else comfy.ops.disable_weight_init
    cfg["dtype"] = dtype
    cfg["device"] = mm.unet_offload_device()
    with torch.no_grad():
        control_model = comfy.cldm.cldm.ControlNet(**cfg)
        if arch.endswith("_lite"):
            control_model.input_hint_block = _lite_hint_block(control_model, cfg["model_channels"],
                                                              cfg["operations"], dtype)
        fill_parameters(control_model, seed)
    return comfy.controlnet.ControlNet(control_model, global_average_pooling=False,
                                       load_device=mm.get_torch_device(), manual_cast_dtype=cast)
