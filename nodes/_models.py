"""Checks and glue for the host's models (MODEL, VAE, CONTROL_NET, CONDITIONING); imported only at run time.

About 600 lines on purpose: the model checks (which family, which schedule, which ControlNet, which control image,
which latent layout) and the one place refiner images go through the model and the VAE (:func:`diffuse_images`,
with the encode/decode rules for image and video VAEs it shares with the sampler, and how many images one call
takes, :func:`fitting_batch`) read the same introspection of the host's MODEL and VAE and are one unit of
host-facing glue; the node modules stay thin by calling it. Qwen-Image's
per-view model-patch control, which builds on it, is :mod:`._patch_control`."""

from __future__ import annotations

from ..gtex_core import LOGGER_NAME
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
        from ._patch_control import check_patch_controls  # imported here: it builds on this module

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


def to_model_latents(model, latents):
    """(N, C, h, w) latents in the layout the model takes: (N, C, 1, h, w) for a model with a time axis."""
    return latents.unsqueeze(2) if latent_dimensions(model) == 3 and latents.ndim == 4 else latents


def from_model_latents(latents):
    """(N, C, 1, h, w) -> (N, C, h, w); image latents unchanged."""
    if latents.ndim == 5:
        if latents.shape[2] != 1:
            raise ModelCompatibilityError(f"expected latents of one frame, got {tuple(latents.shape)}")
        return latents[:, :, 0]
    return latents


def encode_images(vae, pixels):
    """(N, H, W, 3) in [0, 1] -> (N, C, h, w) latents. A video VAE reads a batch as the frames of one clip, so
    there each image is encoded as a clip of one frame."""
    import torch

    if vae_dimensions(vae) != 3:
        return vae.encode(pixels)
    return torch.cat([from_model_latents(vae.encode(pixels[i:i + 1])) for i in range(pixels.shape[0])])


class PerImageEncoder:
    """A video VAE as a ControlNet uses it: a batch of hints is encoded image by image (one frame each, latents
    with their time axis, as the ControlNet's latent format takes them); everything else is the VAE's own."""

    def __init__(self, vae):
        self._vae = vae

    def encode(self, pixels):
        import torch

        return torch.cat([self._vae.encode(pixels[i:i + 1]) for i in range(pixels.shape[0])])

    def __getattr__(self, name):
        if name.startswith("__") or name == "_vae":  # copy protocols look these up before _vae is set
            raise AttributeError(name)
        return getattr(self._vae, name)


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


def attach_control(conditionings, control_net, hint, strength, start, end, vae=None):
    """Copies of each conditioning in ``conditionings`` with ``control_net`` applied to every entry, hint
    (N, 3, H, W) in view order; like core ControlNetApplyAdvanced: chains onto a ControlNet already there, and
    the conditionings share one ControlNet copy per previous one, so the host can batch cond and uncond. A
    ControlNet that takes its hint as a latent (FLUX's and SD3.5's: ``latent_format`` set) gets ``vae`` to
    encode it with, as core's node passes its VAE input."""
    takes_latents = getattr(control_net, "latent_format", None) is not None
    if takes_latents and vae is None:
        raise ModelCompatibilityError(f"the CONTROL_NET ({type(getattr(control_net, 'control_model', None)).__name__})"
                                      " encodes its hint with the VAE, and none was given")
    if takes_latents and vae_dimensions(vae) == 3:
        vae = PerImageEncoder(vae)  # one hint per view, not the frames of one clip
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
                c_net = control_net.copy()
                if takes_latents:
                    c_net = c_net.set_cond_hint(hint, strength, (start, end), vae=vae)
                else:
                    c_net = c_net.set_cond_hint(hint, strength, (start, end))
                c_net.set_previous_controlnet(prev)
                cnets[prev] = c_net
            d["control"] = c_net
            d["control_apply_to_uncond"] = False
            out.append([emb, d])
        result.append(out)
    return result


def control_inputs(conditionings_pos_neg, control_net, hint, strength, start, end, both_sides: bool, vae=None):
    """(positive, negative) with the depth ControlNet attached to both, or to the positive only (``vae``: for a
    ControlNet that encodes its hint, :func:`attach_control`)."""
    positive, negative = conditionings_pos_neg
    if both_sides:
        return tuple(attach_control([positive, negative], control_net, hint, strength, start, end, vae))
    (positive,) = attach_control([positive], control_net, hint, strength, start, end, vae)
    return positive, negative


def _log():
    import logging

    return logging.getLogger(LOGGER_NAME)


def is_cross_view_vae(vae) -> bool:
    """True for a VAE copy made by GTexStyleConsistency (its decoder shares statistics over the batch)."""
    return bool(getattr(vae, "gtex_cross_view", False))


def oom_errors() -> tuple:
    """The out-of-memory exception types (the host's OOM_EXCEPTION is plain Exception on some builds, which would
    also catch Cancel: never use that one)."""
    import comfy.model_management as mm
    import torch

    types = {t for t in (getattr(torch, "OutOfMemoryError", None), getattr(mm, "OOM_EXCEPTION", None))
             if isinstance(t, type) and t is not Exception}
    return tuple(types) or (torch.cuda.OutOfMemoryError,)


def decode_memory(vae, shape) -> int:
    """Bytes the host estimates for decoding latents of ``shape`` (N, C, h, w) or (N, C, 1, h, w) as one batch."""
    shape = tuple(shape)
    if vae_dimensions(vae) == 3 and len(shape) == 4:
        shape = (shape[0], shape[1], 1, *shape[2:])
    per_image = vae.memory_used_decode((1, *shape[1:]), vae.vae_dtype)
    return int(per_image) * int(shape[0])


def check_decode_fits(vae, shape, node: str) -> None:
    """Refuse, before sampling, a one-batch decode of a cross-view VAE that cannot fit its device at all.

    A plain VAE never needs this (the host's decode slices the batch); a cross-view one must decode the N views
    together, and the whole device's memory is the most it can get."""
    import comfy.model_management as mm

    if not is_cross_view_vae(vae):
        return
    device = getattr(vae, "device", None) or mm.get_torch_device()
    if getattr(device, "type", str(device)) == "cpu":
        return  # system memory: the decode's own fallback handles it
    need = decode_memory(vae, shape)
    total = int(mm.get_total_memory(device))
    if need > 0.95 * total:
        n, _, h, w = shape
        raise ModelCompatibilityError(
            f"{node}: decoding {n} views of {w * 8}x{h * 8} as one batch with the style-consistent VAE needs about "
            f"{need / 2**30:.1f} GB, and {device} has {total / 2**30:.1f} GB in all. Lower view_size or the number "
            "of views, start ComfyUI with --fp16-vae or --bf16-vae, or turn vae_decoder off in GenesisTex Style "
            "Consistency (the host then decodes the views in slices)."
        )


def decode_views(vae, samples):
    """Decode (N, C, h, w) latents (or (N, C, 1, h, w): one frame each) as ONE batch -> (N, H, W, 3) in [0, 1].

    A style-consistent VAE must see all N views at once (its group norms and mid-block attention span the
    batch), and VAE.decode splits batches by free memory, so the first-stage model is called on the whole batch
    after asking the host for the memory it needs (the host's own ``memory_used_decode`` estimate). Out of memory: a
    plain VAE falls back to the host's decode (slices the batch, tiles: each image alone is exact); a
    cross-view one decodes on the CPU, which keeps its statistics exact, with one log line.
    """
    import comfy.model_management as mm
    import torch

    samples = from_model_latents(samples)
    if vae_dimensions(vae) == 3:  # a video VAE: each view a clip of one frame
        samples = samples.unsqueeze(2)
    need = decode_memory(vae, samples.shape)
    try:
        mm.load_models_gpu([vae.patcher], memory_required=need)
        with torch.no_grad():
            out = vae.first_stage_model.decode(samples.to(vae.device, vae.vae_dtype))
    except oom_errors():
        out = None
        mm.soft_empty_cache()
    if out is None:
        if not is_cross_view_vae(vae):
            _log().warning("GenesisTex: out of memory decoding %d views at once; the host decodes them in slices",
                           samples.shape[0])
            images = vae.decode(samples)[..., :3]
            return images.reshape(-1, *images.shape[-3:]).to(mm.intermediate_device()).float().contiguous()
        _log().warning("GenesisTex: out of memory decoding %d views with the style-consistent VAE on %s; decoding "
                       "them on the CPU (same result, slower)", samples.shape[0], vae.device)
        out = _decode_on_cpu(vae, samples)
    if out.ndim == 5:  # (N, 3, 1, H, W)
        out = out[:, :, 0]
    images = vae.process_output(out.float())
    return images.movedim(1, -1).to(mm.intermediate_device()).contiguous()


def _decode_on_cpu(vae, samples):
    """The one-batch decode on the CPU, with the VAE's patches applied there and removed afterwards."""
    import comfy.model_management as mm
    import torch

    mm.unload_all_models()
    mm.soft_empty_cache()
    cpu = torch.device("cpu")
    vae.patcher.patch_model(device_to=cpu)
    try:
        with torch.no_grad():
            return vae.first_stage_model.decode(samples.to(cpu, vae.vae_dtype))
    finally:
        vae.patcher.unpatch_model(device_to=vae.patcher.offload_device)


def model_sampling_of(model):
    """The ``model_sampling`` object the host will sample ``model`` with, object patches included (core
    ModelSamplingDiscrete / ModelSamplingContinuousEDM / ... nodes patch it on a clone)."""
    get = getattr(model, "get_model_object", None)
    if get is not None:  # v0.3.64
        return get("model_sampling")
    patches = getattr(model, "object_patches", {}) or {}  # March 2024: same lookup by hand
    return patches.get("model_sampling", model.model.model_sampling)


def _sampling_type_name(ms) -> str:
    bases = [b.__name__ for b in type(ms).__mro__[1:] if b.__module__.startswith("comfy")]
    return f"{type(ms).__name__} ({', '.join(bases[:3])})" if bases else type(ms).__name__


def noise_schedule(model, node: str):
    """The model's :class:`~gtex_core.sampling.NoiseSchedule`, from the sampling object the host will use.

    Supported: noise added as x = x0 + sigma eps (the host's EPS family: eps, v-prediction, EDM, x0, LCM, zero
    terminal SNR) on a discrete grid (ModelSamplingDiscrete and its subclasses) or in continuous time
    (ModelSamplingContinuousEDM / ContinuousV), and flow matching, x = (1 - sigma) x0 + sigma eps (CONST with
    ModelSamplingDiscreteFlow or ModelSamplingFlux: their shifted sigma grids, shift patches included). Other
    noise forms are refused, naming the type.
    """
    import comfy.model_sampling as cms

    from ..gtex_core import sampling as gs

    ms = model_sampling_of(model)
    kind = _sampling_type_name(ms)
    flows = tuple(c for c in (getattr(cms, "ModelSamplingDiscreteFlow", None), getattr(cms, "ModelSamplingFlux", None))
                  if c is not None)
    if is_flow_model(model) and isinstance(ms, flows):
        grid = ms.sigmas.detach().float().cpu()
        return gs.NoiseSchedule(kind, grid, float(grid[0]), float(grid[-1]), flow=True)
    refused = tuple(c for c in (getattr(cms, "CONST", None), getattr(cms, "COSMOS_RFLOW", None),
                                getattr(cms, "StableCascadeSampling", None)) if c is not None)
    if isinstance(ms, refused) or not isinstance(ms, cms.EPS):
        raise ModelCompatibilityError(
            f"{node} samples models whose noise is added as x0 + sigma * noise (eps, v-prediction, EDM, LCM) or "
            f"flow-matching models on a discrete or FLUX sigma grid; the MODEL {model_kind(model)} samples with "
            f"{kind}. Remove the ModelSampling node in front of it or use an SD1.x/SD2.x/SDXL, FLUX or SD3 model."
        )
    continuous = tuple(c for c in (getattr(cms, "ModelSamplingContinuousEDM", None),) if c is not None)
    if isinstance(ms, continuous):
        return gs.NoiseSchedule(kind, None, float(ms.sigma_min), float(ms.sigma_max))
    if isinstance(ms, cms.ModelSamplingDiscrete):
        grid = ms.sigmas.detach().float().cpu()
        return gs.NoiseSchedule(kind, grid, float(grid[0]), float(grid[-1]))
    raise ModelCompatibilityError(
        f"{node}: the MODEL {model_kind(model)} samples with {kind}, which is neither a discrete-timestep nor a "
        "continuous EDM schedule; use an SD1.x/SD2.x/SDXL model or remove the ModelSampling node in front of it."
    )


def load_device(model):
    """The device the host runs ``model`` on (geometry that feeds it each iteration lives there too)."""
    import comfy.model_management as mm

    return getattr(model, "load_device", None) or mm.get_torch_device()


def counting_work(model, work):
    """A clone of ``model`` that adds every call of its diffusion model to ``work`` (:class:`ModelWork`): the
    latent's batch x height x width, as the host hands it over (cond and uncond batched together, or not). Chains
    onto a model function wrapper already set (e.g. style consistency's)."""
    counted = model.clone()
    previous = counted.model_options.get("model_function_wrapper")

    def wrapper(apply_model, args):
        x = args["input"]
        work.add(int(x.shape[0]), int(x.shape[-2]), int(x.shape[-1]))
        if previous is not None:
            return previous(apply_model, args)
        return apply_model(args["input"], args["timestep"], **args["c"])

    counted.set_model_unet_function_wrapper(wrapper)
    return counted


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


def with_control_image(conditionings, vae, hints):
    """Copies of ``conditionings`` whose entries carry the VAE latents of ``hints`` (N, H, W, 3), one per view
    in view order, as the image a control-image model reads (``concat_latent_image``, as core
    InstructPixToPixConditioning gives it)."""
    latents = encode_images(vae, hints[..., :3].float())
    return [[[e, {**o, "concat_latent_image": latents}] for e, o in c] for c in conditionings]


def is_inpaint_model(model) -> bool:
    """True for inpainting checkpoints (9-channel UNet input: latent + mask + masked-image latent)."""
    dm = getattr(getattr(model, "model", None), "diffusion_model", None)
    return int(getattr(dm, "in_channels", 4)) == 9


def diffuse_image(model, positive, negative, vae, image, *, seed, hint=None, mask=None, **settings):
    """One image through the user's model (:func:`diffuse_images` with a batch of one): image (H, W, 3), hint/mask
    (H, W) -> (H, W, 3)."""
    return diffuse_images(model, positive, negative, vae, image[None], seeds=[seed],
                          hints=None if hint is None else hint[None], masks=None if mask is None else mask[None],
                          **settings)[0]


def diffuse_images(model, positive, negative, vae, images, *, seeds, steps, cfg, denoise, hints=None,
                   control_net=None, control_strength=1.0, control_start=0.0, control_end=1.0, control_uncond=True,
                   masks=None, eta=1.0, node="GenesisTex refinement", keep_left: int = 0):
    """Images through the user's model the way core nodes do it, as one batch: VAE-encode, re-noise to the
    fraction ``denoise`` of the paper's linear time schedule (:meth:`NoiseSchedule.linear_time`), sample ``steps``
    DDIM steps with ``eta`` (the paper's sigma_i is eta 1: the host's euler_ancestral; eta 0: its deterministic
    euler), depth ControlNet on both prompts (or the positive only: ``control_uncond`` off), optional inpainting
    masks (latent blending, or the host's inpaint conditioning for 9-channel checkpoints), decode. Each image has
    its own seed and its own noise (the starting noise and every ancestral step's), so an image comes out the
    same in a batch as alone. ``keep_left``: pixel columns on the left (a multiple of 8) that come back as they
    went in, not decoded (the inpainting canvas's reference half: its mask keeps it and its pixels are not used;
    the rest is decoded as an image of its own, so the decoder's statistics are that part's alone). images
    (B, H, W, 3), hints/masks (B, H, W), ``seeds`` B ints -> (B, H, W, 3)."""
    import comfy.k_diffusion.sampling as kds
    import comfy.sample
    import comfy.samplers
    import latent_preview
    import torch

    if not 0.0 <= eta <= 1.0:  # also refuses NaN
        raise ModelCompatibilityError(f"{node}: eta must lie in [0, 1], got {eta}")
    if len(seeds) != images.shape[0]:
        raise ModelCompatibilityError(f"{node}: {len(seeds)} seeds for {images.shape[0]} images")
    if keep_left % 8 or not 0 <= keep_left < images.shape[2]:
        raise ModelCompatibilityError(f"{node}: keep_left must be a multiple of 8 inside the image, got {keep_left}")
    sigmas = noise_schedule(model, node).linear_time(int(steps), float(denoise)).float()
    pixels = images[..., :3].float()
    latent = to_model_latents(model, encode_images(vae, pixels))
    noise_mask = None
    if masks is not None:
        noise_mask = to_model_latents(model, masks.float()[:, None])  # one mask per image, not per frame
        if is_inpaint_model(model):
            hard = (masks > 0.5).float()[..., None]
            concat = encode_images(vae, pixels * (1 - hard) + 0.5 * hard)
            extra = {"concat_latent_image": concat, "concat_mask": noise_mask}
            positive = [[e, {**o, **extra}] for e, o in positive]
            negative = [[e, {**o, **extra}] for e, o in negative]
    if hints is not None:  # model-patch controls (Qwen-Image's): each image's own hint
        from ._patch_control import set_view_control_images, with_view_control_images

        rgb = hints.float()[..., None].expand(-1, -1, -1, 3)
        if not set_view_control_images(model, rgb):  # wrapped once by the node's painter, else here
            model = with_view_control_images(model, vae, rgb)
    if hints is not None and reads_control_image(model):
        positive, negative = with_control_image((positive, negative), vae, hints.float()[..., None].expand(
            -1, -1, -1, 3))
    if control_net is not None and hints is not None:
        h = hints.float()[:, None].expand(-1, 3, -1, -1)
        positive, negative = control_inputs((positive, negative), control_net, h, control_strength, control_start,
                                            control_end, control_uncond, vae)
    noise = torch.cat([comfy.sample.prepare_noise(latent[i:i + 1], int(s)) for i, s in enumerate(seeds)])

    def sampler_function(model_k, x, sigmas_dev, extra_args=None, callback=None, disable=None):
        if eta == 0:
            return kds.sample_euler(model_k, x, sigmas_dev, extra_args=extra_args, callback=callback,
                                    disable=disable)
        return kds.sample_euler_ancestral(model_k, x, sigmas_dev, extra_args=extra_args, callback=callback,
                                          disable=disable, eta=float(eta), s_noise=1.0,
                                          noise_sampler=per_image_noise(x, seeds))

    callback = latent_preview.prepare_callback(model, int(steps))
    samples = comfy.sample.sample_custom(model, noise, float(cfg), comfy.samplers.KSAMPLER(sampler_function),
                                         sigmas, positive, negative, latent, noise_mask=noise_mask,
                                         callback=callback, disable_pbar=True, seed=int(seeds[0]))
    out = decode_views(vae, samples[..., keep_left // 8:])
    if keep_left:
        out = torch.cat([pixels[:, :, :keep_left].to(out), out], dim=2)
    if out.shape[1:3] != images.shape[1:3]:
        raise ModelCompatibilityError(f"the VAE decoded a {images.shape[2]}x{images.shape[1]} image to "
                                      f"{out.shape[2]}x{out.shape[1]}; use the VAE that matches the model")
    return out.to(images.device, torch.float32)


def per_image_noise(x, seeds):
    """A k-diffusion noise sampler drawing each image's noise from its own generator (seeded ``seed``), so the
    ancestral steps of an image do not depend on the batch it is in."""
    import torch

    generators = [torch.Generator(device=x.device).manual_seed(int(s)) for s in seeds]

    def sample(sigma, sigma_next):
        return torch.cat([torch.randn((1, *x.shape[1:]), dtype=x.dtype, layout=x.layout, device=x.device,
                                      generator=g) for g in generators])

    return sample


#: On a CPU, the most latent pixels (batch x h x w, cond and uncond) a batched model call is given. Measured on
#: SD1.5 + depth ControlNet (2 threads, fp32; time per view against one view per call): 11 x 22 latents (a 128²
#: view's compact canvas) 2 and 4 at a time took 0.71x and 0.56x, 32 x 32 two and four at a time 0.86x and 0.73x,
#: 32 x 64 two at a time (8192 latent pixels with CFG) 0.92x, a 45 x 90 canvas (512² views) two at a time 1.05x.
#: Small latents leave the cores waiting on the weights; large ones keep them busy one image at a time.
CPU_CALL_LATENT_PIXELS = 8192


def fitting_batch(model, vae, count: int, image_shape, cfg: float) -> int:
    """How many of ``count`` images of ``image_shape`` (H, W) one model call can take on the model's device:
    the host's own estimates (the model's working memory for the batch, cond and uncond; decoding it) against
    the device's free memory, less the weights while they are not loaded. On a CPU also at most
    :data:`CPU_CALL_LATENT_PIXELS` per call (batches pay there only on small latents). Never below 1."""
    import comfy.model_management as mm

    from ..gtex_core.model_work import guidance_batch

    device = load_device(model)
    if count <= 1:
        return 1
    height, width = int(image_shape[0]) // 8, int(image_shape[1]) // 8
    cpu = str(device) == "cpu"
    if cpu:
        count = min(int(count), CPU_CALL_LATENT_PIXELS // (guidance_batch(cfg) * max(1, height * width)))
    free = mm.get_free_memory(device)
    loaded = cpu or any(getattr(getattr(lm, "model", None), "model", None) is model.model
                        for lm in getattr(mm, "current_loaded_models", []))
    if not loaded:  # (on a CPU the weights already sit in its memory)
        free -= model.model_size()
    channels = int(getattr(getattr(model.model, "latent_format", None), "latent_channels", 4))
    for batch in range(int(count), 1, -1):
        need = model.model.memory_required([guidance_batch(cfg) * batch, channels, height, width])
        need += decode_memory(vae, (batch, channels, height, width))
        if need <= free:
            return batch
    return 1
