"""Checks and glue for the host's models (MODEL, VAE, CONTROL_NET, CONDITIONING); imported only at run time."""

from __future__ import annotations


class ModelCompatibilityError(TypeError):
    """The given model, VAE or ControlNet cannot be used together; the message names both."""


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


def attach_control(conditionings, control_net, hint, strength, start, end):
    """Copies of each conditioning in ``conditionings`` with ``control_net`` applied to every entry, hint
    (N, 3, H, W) in view order; like core ControlNetApplyAdvanced: chains onto a ControlNet already there, and
    the conditionings share one ControlNet copy per previous one, so the host can batch cond and uncond."""
    cnets = {}
    result = []
    for conditioning in conditionings:
        out = []
        for emb, opts in conditioning:
            d = opts.copy()
            prev = d.get("control", None)
            if prev in cnets:
                c_net = cnets[prev]
            else:
                c_net = control_net.copy().set_cond_hint(hint, strength, (start, end))
                c_net.set_previous_controlnet(prev)
                cnets[prev] = c_net
            d["control"] = c_net
            d["control_apply_to_uncond"] = False
            out.append([emb, d])
        result.append(out)
    return result


def decode_views(vae, samples):
    """Decode (N, 4, h, w) latents as ONE batch -> (N, H, W, 3) in [0, 1].

    VAE.decode splits batches by free memory and falls back to tiling, which would break cross-view statistics
    of a style-consistent decoder; so the first-stage model is called on the whole batch (DESIGN.md §6).
    """
    import comfy.model_management as mm
    import torch

    mm.load_models_gpu([vae.patcher])
    with torch.no_grad():
        out = vae.first_stage_model.decode(samples.to(vae.device, vae.vae_dtype))
    images = vae.process_output(out.float())
    return images.movedim(1, -1).to(mm.intermediate_device()).contiguous()


def sigma_of_timestep(model):
    ms = model.model.model_sampling
    return ms.sigma, int(ms.sigmas.shape[0]) - 1


def is_inpaint_model(model) -> bool:
    """True for inpainting checkpoints (9-channel UNet input: latent + mask + masked-image latent)."""
    dm = getattr(getattr(model, "model", None), "diffusion_model", None)
    return int(getattr(dm, "in_channels", 4)) == 9


def diffuse_image(model, positive, negative, vae, image, *, seed, steps, cfg, denoise, hint=None, control_net=None,
                  control_strength=1.0, control_start=0.0, control_end=1.0, mask=None):
    """One image through the user's model the way core nodes do it: VAE-encode, DDIM (the paper's sampler) from
    ``denoise``, depth ControlNet on the positive side, optional inpainting mask (latent blending, or the host's
    inpaint conditioning for 9-channel checkpoints), decode. image (H, W, 3), hint/mask (H, W) -> (H, W, 3)."""
    import comfy.sample
    import latent_preview
    import torch

    pixels = image[None, ..., :3].float()
    latent = vae.encode(pixels)
    noise_mask = None
    if mask is not None:
        noise_mask = mask.float()[None, None]
        if is_inpaint_model(model):
            hard = (mask > 0.5).float()[None, ..., None]
            concat = vae.encode(pixels * (1 - hard) + 0.5 * hard)
            extra = {"concat_latent_image": concat, "concat_mask": noise_mask}
            positive = [[e, {**o, **extra}] for e, o in positive]
            negative = [[e, {**o, **extra}] for e, o in negative]
    if control_net is not None and hint is not None:
        h = hint.float()[None, None].expand(1, 3, -1, -1)
        (positive,) = attach_control([positive], control_net, h, control_strength, control_start, control_end)
    noise = comfy.sample.prepare_noise(latent, int(seed))
    callback = latent_preview.prepare_callback(model, int(steps))
    samples = comfy.sample.sample(model, noise, int(steps), float(cfg), "ddim", "ddim_uniform", positive, negative,
                                  latent, denoise=float(denoise), noise_mask=noise_mask, callback=callback,
                                  disable_pbar=True, seed=int(seed))
    out = decode_views(vae, samples)[0]
    if out.shape[:2] != image.shape[:2]:
        raise ModelCompatibilityError(f"the VAE decoded a {image.shape[1]}x{image.shape[0]} image to "
                                      f"{out.shape[1]}x{out.shape[0]}; use the VAE that matches the model")
    return out.to(image.device, torch.float32)
