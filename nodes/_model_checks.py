"""What the host's models are and whether they go together (MODEL, VAE, CONTROL_NET): family, latent layout,
control inputs; a mismatch is refused before any work, naming both. Imported only at run time."""

from __future__ import annotations

from ..gtex_core.errors import GTexError


class ModelCompatibilityError(GTexError, TypeError):
    """The given model, VAE or ControlNet cannot be used together; the message names both. A GTexError (the CLI
    and the executor's report give its message in one line); TypeError kept as a base for callers that caught it."""


def _text_context_and_adm(module):
    """(context dim, adm input dim or None) of a UNet or ControlNet, read off its layers."""
    context = None
    for name, sub in module.named_modules():
        if name.endswith("attn2.to_k") and hasattr(sub, "in_features"):
            context = int(sub.in_features)
            break
    adm = None
    label = getattr(module, "label_emb", None)
    if label is not None:
        for sub in label.modules():
            if hasattr(sub, "in_features"):
                adm = int(sub.in_features)
                break
    return context, adm


def model_kind(model) -> str:
    base = getattr(model, "model", None)
    config = getattr(base, "model_config", None)
    return type(config).__name__ if config is not None else type(base).__name__


def model_sampling_of(model):
    """The ``model_sampling`` object the host will sample ``model`` with, object patches included (core
    ModelSamplingDiscrete / ModelSamplingContinuousEDM / ... nodes patch it on a clone)."""
    get = getattr(model, "get_model_object", None)
    if get is not None:  # v0.3.64
        return get("model_sampling")
    patches = getattr(model, "object_patches", {}) or {}  # March 2024: same lookup by hand
    return patches.get("model_sampling", model.model.model_sampling)


def is_flow_model(model) -> bool:
    """True for a flow-matching model (the host's CONST sampling: FLUX, SD3, AuraFlow, Qwen-Image...)."""
    import comfy.model_sampling as cms

    const = getattr(cms, "CONST", None)
    try:
        return const is not None and isinstance(model_sampling_of(model), const)
    except AttributeError:  # not a ModelPatcher (nothing the host could sample)
        return False


def latent_channels(model) -> int:
    """The channels of the model's latent (4 for SD1.x/SD2.x/SDXL, 16 for FLUX and SD3)."""
    return int(getattr(getattr(getattr(model, "model", None), "latent_format", None), "latent_channels", 4))


def is_unet(model) -> bool:
    """True when the MODEL's diffusion model is a Stable Diffusion UNet."""
    from comfy.ldm.modules.diffusionmodules.openaimodel import UNetModel

    return isinstance(getattr(getattr(model, "model", None), "diffusion_model", None), UNetModel)


#: Image models whose latents have a time axis of one frame (Wan 2.1's latent format, a video VAE): the nodes
#: keep (N, C, h, w) latents and give the host (N, C, 1, h, w). Video models (Wan, HunyuanVideo...) are refused.
TIME_AXIS_IMAGE_MODELS = ("QwenImage",)


def latent_dimensions(model) -> int:
    """2 for image latents (N, C, h, w); 3 for latents with a time axis (N, C, T, h, w)."""
    return int(getattr(getattr(getattr(model, "model", None), "latent_format", None), "latent_dimensions", 2))


def diffusion_model_of(model, node: str):
    """The diffusion model of a ComfyUI MODEL that texture-space sampling and the refiners can run: a Stable
    Diffusion UNet (4-channel latents) or a flow-matching image model (FLUX, SD3: CONST sampling on a 2-D
    latent; Qwen-Image: one frame of a 3-D latent). Refuses the rest (video, audio, 3D models), naming the model
    type."""
    from comfy.ldm.modules.diffusionmodules.openaimodel import UNetModel

    base = getattr(model, "model", None)
    dm = getattr(base, "diffusion_model", None)
    if isinstance(dm, UNetModel):
        return unet_of(model, node)
    dimensions = latent_dimensions(model)
    image_model = dimensions == 2 or (dimensions == 3 and type(base).__name__ in TIME_AXIS_IMAGE_MODELS)
    if dm is not None and is_flow_model(model) and image_model:
        check_patch_controls(model, node)
        return dm
    raise ModelCompatibilityError(
        f"{node} needs an image diffusion model: a Stable Diffusion UNet (SD1.x, SD2.x, SDXL) or a flow-matching "
        f"image model (FLUX, SD3, Qwen-Image); the MODEL input is {model_kind(model)} ({type(dm).__name__}"
        + (", a video model" if dimensions == 3 else "") + ").")


def vae_dimensions(vae) -> int:
    """2 for an image VAE; 3 for a video VAE (Wan 2.1's, which Qwen-Image uses): latents with a time axis."""
    return int(getattr(vae, "latent_dim", 2))


def check_vae(model, vae, node: str) -> None:
    """Refuse, before any work, a VAE whose latents are not the model's (channels, or a time axis)."""
    want = (latent_channels(model), latent_dimensions(model))
    have = (int(getattr(vae, "latent_channels", want[0])), vae_dimensions(vae))
    if have != want:
        def describe(channels, dims):
            return f"{channels}-channel " + ("latents with a time axis" if dims == 3 else "image latents")

        raise ModelCompatibilityError(
            f"{node}: the VAE makes {describe(*have)}; the MODEL {model_kind(model)} takes {describe(*want)}. "
            "Connect the VAE made for this model (e.g. qwen_image_vae.safetensors for Qwen-Image, ae.safetensors "
            "for FLUX, the checkpoint's own VAE for SD).")


def unet_of(model, node: str):
    """The diffusion model of a ComfyUI MODEL; refuses non-UNet models (DiT, flow transformers...)."""
    from comfy.ldm.modules.diffusionmodules.openaimodel import UNetModel

    base = getattr(model, "model", None)
    dm = getattr(base, "diffusion_model", None)
    if not isinstance(dm, UNetModel):
        raise ModelCompatibilityError(
            f"{node} needs a Stable Diffusion UNet model (SD1.x, SD2.x or SDXL); the MODEL input is "
            f"{model_kind(model)} ({type(dm).__name__}). Load an SD1.5/SD2/SDXL checkpoint."
        )
    channels = getattr(getattr(base, "latent_format", None), "latent_channels", 4)
    if channels != 4:
        raise ModelCompatibilityError(
            f"{node} needs a 4-channel latent model; {model_kind(model)} uses {channels} latent channels."
        )
    return dm


def check_control_net(model, control_net, node: str) -> None:
    """Refuse a ControlNet made for another model family (e.g. an SDXL ControlNet on an SD1.5 model)."""
    if not hasattr(control_net, "set_cond_hint"):
        raise ModelCompatibilityError(f"{node}: CONTROL_NET input is a {type(control_net).__name__}, not a ControlNet")
    cmodel = getattr(control_net, "control_model", None)
    if cmodel is None:  # T2I adapters, ControlLoRA before loading: nothing to compare
        return
    import comfy.cldm.cldm

    if not isinstance(cmodel, comfy.cldm.cldm.ControlNet):  # a FLUX/SD3 ControlNet: the host checks its inputs
        if not is_flow_model(model):
            raise ModelCompatibilityError(
                f"{node}: the CONTROL_NET ({type(cmodel).__name__}) is made for a transformer model; the MODEL is "
                f"{model_kind(model)}, a UNet. Load a ControlNet for {model_kind(model)}.")
        return
    if is_flow_model(model):
        raise ModelCompatibilityError(
            f"{node}: the CONTROL_NET is a Stable Diffusion UNet ControlNet; the MODEL is {model_kind(model)}, a "
            "flow-matching transformer. Load a ControlNet made for it (e.g. a FLUX or SD3.5 depth ControlNet).")
    m_ctx, m_adm = _text_context_and_adm(unet_of(model, node))
    c_ctx, c_adm = _text_context_and_adm(cmodel)
    if (c_ctx is not None and m_ctx is not None and c_ctx != m_ctx) or ((c_adm is None) != (m_adm is None)) or (
            c_adm is not None and m_adm is not None and c_adm != m_adm):
        def describe(ctx, adm):
            fam = "SDXL-type" if adm else "SD1.x/SD2.x-type"
            return f"{fam}, text context {ctx}" + (f", adm {adm}" if adm else "")

        raise ModelCompatibilityError(
            f"{node}: the ControlNet ({describe(c_ctx, c_adm)}) does not match the model {model_kind(model)} "
            f"({describe(m_ctx, m_adm)}). Load the depth ControlNet made for this model family "
            "(e.g. control_v11f1p_sd15_depth for SD1.5, an SDXL depth ControlNet for SDXL)."
        )


def is_cross_view_vae(vae) -> bool:
    """True for a VAE copy made by GTexStyleConsistency (its decoder shares statistics over the batch)."""
    return bool(getattr(vae, "gtex_cross_view", False))


def is_inpaint_model(model) -> bool:
    """True for inpainting checkpoints (9-channel UNet input: latent + mask + masked-image latent)."""
    dm = getattr(getattr(model, "model", None), "diffusion_model", None)
    return int(getattr(dm, "in_channels", 4)) == 9


def reads_control_image(model) -> bool:
    """True for a FLUX model that takes a control image's latent beside its own (FLUX.1-Depth-dev / Canny-dev, or
    FLUX dev with their control LoRA, which widens the image input when the host applies its patches): its image
    input has more than the latent channels (the host's ``Flux.concat_cond`` rule)."""
    base = getattr(model, "model", None)
    dm = getattr(base, "diffusion_model", None)
    img_in = getattr(dm, "img_in", None)
    if not is_flow_model(model) or img_in is None or not hasattr(img_in, "weight"):
        return False
    if "diffusion_model.img_in.weight" in (getattr(model, "patches", None) or {}):
        return True  # a control LoRA: the patched weight is wider (zero-filled concat channels when it is not)
    patch = int(getattr(dm, "patch_size", 2))
    config = getattr(getattr(base, "model_config", None), "unet_config", None) or {}
    out = int(config.get("out_channels", latent_channels(model)))
    return out < img_in.weight.shape[1] // (patch * patch) <= 2 * out


def load_device(model):
    """The device the host runs ``model`` on (geometry that feeds it each iteration lives there too)."""
    import comfy.model_management as mm

    return getattr(model, "load_device", None) or mm.get_torch_device()


def _double_block_patches(model) -> list:
    return (getattr(model, "model_options", {}) or {}).get("transformer_options", {}).get("patches", {}).get(
        "double_block", [])


def _one_image_controls(model) -> list:
    """The model-patch controls of core QwenImageDiffsynthControlnet on ``model`` (one control image each)."""
    return [p for p in _double_block_patches(model) if type(p).__name__ == "DiffSynthCnetPatch"]


def check_patch_controls(model, node: str) -> None:
    """A model-patch control with a mask (its inpainting variant) marks one image's area: refused, since each
    view gets its own depth in its place."""
    if any(getattr(p, "mask", None) is not None for p in _one_image_controls(model)):
        raise ModelCompatibilityError(
            f"{node}: the MODEL's model-patch control (QwenImageDiffsynthControlnet) has a mask, which marks one "
            "image's area; GenesisTex gives every view its own depth image there. Leave the mask input empty.")
