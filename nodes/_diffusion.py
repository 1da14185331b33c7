"""Refiner images through the user's model as the host's own nodes run them: encode, re-noise, sample with each
image's seed and noise, decode; how many images one call can take on the device; the model's work counted on
the way. Imported only at run time."""

from __future__ import annotations

from ._control import control_inputs, with_control_image
from ._latents import decode_memory, decode_views, encode_images, to_model_latents
from ._model_checks import ModelCompatibilityError, is_inpaint_model, load_device, reads_control_image
from ._patch_control import set_view_control_images, with_view_control_images
from ._schedules import noise_schedule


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

    from ..gtex_core.support.model_work import guidance_batch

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
