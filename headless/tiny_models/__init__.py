"""Tiny random-weight Stable Diffusion models as ComfyUI custom nodes, for the demo and the tests.

Loaded by ``headless/engine.py`` (and the browser test's server) as a custom node package (V1 API). The
models are built from the host's OWN classes and wrapped the way the host's
own loaders wrap checkpoints, so graphs exercise the real engine code paths
(conditioning, ControlNet, samplers, VAE) in about a second on a CPU:

- ``GTexTestTinyCheckpoint`` (like CheckpointLoaderSimple) -> MODEL, CLIP, VAE
    * MODEL: ``comfy.supported_models.SD15`` (or ``SDXL``) config with a tiny
      UNet config -> ``model_base.BaseModel`` (``ModelSamplingDiscrete``, eps)
      -> ``comfy.model_patcher.ModelPatcher``.
    * CLIP: ``comfy.sd.CLIP`` around ``comfy.sd1_clip.SD1ClipModel`` with a
      2-layer, 64-wide CLIP text model (real SD1 tokenizer, 77 tokens).
    * VAE: ``comfy.sd.VAE`` with a 32-channel ``AutoencoderKL``, three
      downsamples (latent = image / 8, 4 channels).
- ``GTexTestTinyControlNet`` (like ControlNetLoader) -> CONTROL_NET:
  ``comfy.cldm.cldm.ControlNet`` with the UNet's config, wrapped in
  ``comfy.controlnet.ControlNet`` (3-channel hint, e.g. a depth image).
- ``GTexTestValue`` outputs a Python object the test registered (any type),
  ``GTexTestSink`` is an output node taking anything (graphs must end in one).

Every parameter is filled deterministically from ``seed`` (ComfyUI builds
layers with skip-init ops, so unfilled memory would be garbage or NaN). Each
tensor's values depend only on (seed, tensor name), so the ControlNet's copy
of the UNet encoder starts equal to the UNet's, as real ControlNets do.

``arch="sdxl"`` gives an SDXL-architecture UNet (``model_base.SDXL``:
linear transformers, ``adm_in_channels`` = pooled text + 6 size embeddings)
with the same plain tiny CLIP: CLIPTextEncode's ``pooled_output`` feeds the
SDXL ``y`` vector. It is not SDXL's two-encoder text stack.
"""

from __future__ import annotations

import json
import os
import tempfile
import zlib

import torch

import comfy.cldm.cldm
import comfy.controlnet
import comfy.model_management
import comfy.model_patcher
import comfy.ops
import comfy.sd
import comfy.sd1_clip
import comfy.supported_models
import comfy.supported_models_base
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
    # fp32 everywhere on CPU: no manual casting, deterministic.
    config.set_inference_dtype(torch.float32, None)
    return config


def build_model(seed: int = 0, arch: str = "sd15"):
    """MODEL: a ModelPatcher around the host's BaseModel/SDXL with a tiny UNet."""
    config = _model_config(arch)
    mm = comfy.model_management
    with torch.no_grad():
        model = config.get_model({}, "")
        fill_parameters(model.diffusion_model, seed)
    return comfy.model_patcher.ModelPatcher(model, load_device=mm.get_torch_device(),
                                            offload_device=mm.unet_offload_device())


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


def build_vae(seed: int = 0, lite: bool = False):
    """VAE: comfy.sd.VAE built from a config and a (filled) tiny AutoencoderKL state dict."""
    ddconfig = VAE_LITE_DDCONFIG if lite else VAE_DDCONFIG
    config = {"params": {"embed_dim": VAE_EMBED_DIM, "ddconfig": dict(ddconfig)}}
    with torch.no_grad():
        source = AutoencoderKL(embed_dim=VAE_EMBED_DIM, ddconfig=dict(ddconfig))
        fill_parameters(source, seed)
        state_dict = {k: v.detach().clone() for k, v in source.state_dict().items()}
        del source
        vae = comfy.sd.VAE(sd=state_dict, config=config)
    return vae


def _lite_hint_block(control_model, model_channels: int):
    """A cheap stand-in for cldm's hint encoder (16/16/32/32/96/96/256 channels at full image resolution, run on
    every step: about 40 GFLOP per step for a 1024x2048 inpainting view): three stride-2 convolutions to the latent
    grid, in the host's own TimestepEmbedSequential, so the ControlNet's interface and data flow are unchanged."""
    ops = comfy.ops.disable_weight_init
    seq = type(control_model.input_hint_block)
    return seq(ops.Conv2d(3, 16, 3, padding=1, stride=2), torch.nn.SiLU(),
               ops.Conv2d(16, 32, 3, padding=1, stride=2), torch.nn.SiLU(),
               ops.Conv2d(32, 32, 3, padding=1, stride=2), torch.nn.SiLU(),
               ops.Conv2d(32, model_channels, 3, padding=1))


def build_controlnet(seed: int = 0, arch: str = "sd15"):
    """CONTROL_NET: the host's cldm ControlNet with the tiny UNet's config (3-channel hint)."""
    mm = comfy.model_management
    cfg = dict(_model_config(arch).unet_config)
    cfg.pop("out_channels", None)
    cfg["in_channels"] = 4  # ControlNets see the plain latent, also beside inpainting checkpoints
    cfg["hint_channels"] = 3
    cfg["operations"] = comfy.ops.disable_weight_init
    cfg["device"] = mm.unet_offload_device()
    with torch.no_grad():
        control_model = comfy.cldm.cldm.ControlNet(**cfg)
        if arch.endswith("_lite"):
            control_model.input_hint_block = _lite_hint_block(control_model, cfg["model_channels"])
        fill_parameters(control_model, seed)
    return comfy.controlnet.ControlNet(control_model, global_average_pooling=False,
                                       load_device=mm.get_torch_device(), manual_cast_dtype=None)


# ---------------------------------------------------------------------------- nodes

_SEED = ("INT", {"default": 0, "min": 0, "max": 2**31 - 1})
_ARCH = (list(ARCHS), {"default": "sd15"})


class GTexTestTinyCheckpoint:
    """Tiny random-weight checkpoint (MODEL, CLIP, VAE), like CheckpointLoaderSimple."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"seed": _SEED, "arch": _ARCH}}

    RETURN_TYPES = ("MODEL", "CLIP", "VAE")
    FUNCTION = "load"
    CATEGORY = "GenesisTex/testing"

    def load(self, seed=0, arch="sd15"):
        # Independent seeds per component, all derived from ``seed``.
        return (build_model(seed, arch), build_clip(seed + 1), build_vae(seed + 2, lite=arch.endswith("_lite")))


class GTexTestTinyControlNet:
    """Tiny random-weight ControlNet (e.g. stands in for a depth ControlNet)."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"seed": _SEED, "arch": _ARCH}}

    RETURN_TYPES = ("CONTROL_NET",)
    FUNCTION = "load"
    CATEGORY = "GenesisTex/testing"

    def load(self, seed=0, arch="sd15"):
        return (build_controlnet(seed, arch),)


class AnyType(str):
    """A type string that matches every other type in ComfyUI's validation.

    Both hosts compare types with ``received != expected``; this subclass's
    ``__ne__`` takes priority and always says "equal".
    """

    def __ne__(self, other):
        return False

    __hash__ = str.__hash__


ANY = AnyType("*")


class GTexTestValue:
    """Outputs a Python object that the test put in ``REGISTRY[key]``.

    Lets a graph take exact tensors (IMAGE batches, MASKs, LATENT dicts, ...)
    from the test; the harness's ``Host.put_value`` fills the registry.
    """

    REGISTRY: dict = {}
    VERSIONS: dict = {}

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"key": ("STRING", {"default": "value"})}}

    RETURN_TYPES = (ANY,)
    RETURN_NAMES = ("value",)
    FUNCTION = "get"
    CATEGORY = "GenesisTex/testing"

    @classmethod
    def IS_CHANGED(cls, key="value", **kwargs):
        return cls.VERSIONS.get(key, 0)

    def get(self, key="value"):
        if key not in self.REGISTRY:
            raise KeyError(f"GTexTestValue: no value registered under {key!r} (use host.put_value)")
        return (self.REGISTRY[key],)


class GTexTestSink:
    """An output node that accepts anything, so a graph can end at any node."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"value": (ANY,)}}

    RETURN_TYPES = ()
    FUNCTION = "consume"
    OUTPUT_NODE = True
    CATEGORY = "GenesisTex/testing"

    def consume(self, value=None):
        return {}


class Preview3DStandIn:
    """Stand-in for core ``Preview3D`` on hosts older than it (ComfyUI added it in 2025; the March 2024 test host
    lacks it), with the same inputs and UI output, so shipped workflows that end in Preview3D run there unchanged.
    Registered only when the host has no Preview3D of its own."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"model_file": ("STRING", {"default": "", "multiline": False})},
                "optional": {"camera_info": ("LOAD3D_CAMERA", {})}}

    RETURN_TYPES = ()
    OUTPUT_NODE = True
    FUNCTION = "process"
    CATEGORY = "3d"

    def process(self, model_file, camera_info=None):
        return {"ui": {"result": [model_file, camera_info]}}


NODE_CLASS_MAPPINGS = {
    "GTexTestTinyCheckpoint": GTexTestTinyCheckpoint,
    "GTexTestTinyControlNet": GTexTestTinyControlNet,
    "GTexTestValue": GTexTestValue,
    "GTexTestSink": GTexTestSink,
}
NODE_DISPLAY_NAME_MAPPINGS = {
    "GTexTestTinyCheckpoint": "GTex Test: Tiny Checkpoint",
    "GTexTestTinyControlNet": "GTex Test: Tiny ControlNet",
    "GTexTestValue": "GTex Test: Value",
    "GTexTestSink": "GTex Test: Sink",
}

try:  # the host's own node table: builtins are loaded before custom node packages
    import nodes as _host_nodes

    _HOST_HAS_PREVIEW3D = "Preview3D" in _host_nodes.NODE_CLASS_MAPPINGS
except ImportError:
    _HOST_HAS_PREVIEW3D = False
if not _HOST_HAS_PREVIEW3D:
    NODE_CLASS_MAPPINGS["Preview3D"] = Preview3DStandIn
    NODE_DISPLAY_NAME_MAPPINGS["Preview3D"] = "Preview 3D (GenesisTex stand-in for old hosts)"
