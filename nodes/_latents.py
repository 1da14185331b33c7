"""Latents in and out of the host's VAE: the model's layout (a time axis of one frame for Qwen-Image), image by
image encoding for a video VAE, and decoding N views as one batch (what a style-consistent VAE needs), with the
host's memory estimate and its out-of-memory fallbacks. Imported only at run time."""

from __future__ import annotations

from ..gtex_core import LOGGER_NAME
from ._model_checks import ModelCompatibilityError, is_cross_view_vae, latent_dimensions, vae_dimensions


def _log():
    import logging

    return logging.getLogger(LOGGER_NAME)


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
