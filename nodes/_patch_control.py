"""Qwen-Image's block-wise model-patch control (core ModelPatchLoader + QwenImageDiffsynthControlnet) with one
control image per view: the patch holds one image for every call, and GenesisTex gives it each view's depth hint
in its place. Imported only at run time."""

from __future__ import annotations

from ._latents import PerImageEncoder, _log
from ._model_checks import ModelCompatibilityError, _double_block_patches, _one_image_controls, vae_dimensions


class PerViewPatchControl:
    """Core's block-wise model-patch control (QwenImageDiffsynthControlnet) with each view's own control image:
    the patch's model and strength, the views' depth hints (N, H, W, 3) in view order (:meth:`set_hints`),
    encoded once (a video VAE one frame each) and repeated for each cond/uncond chunk of a batch, as the host
    repeats a ControlNet's."""

    def __init__(self, patch, vae):
        import copy

        self.inner = copy.copy(patch)  # the user's patch keeps its image
        self.inner.vae = PerImageEncoder(vae) if vae_dimensions(vae) == 3 else vae
        self.per_view = None
        self.views = 0

    def set_hints(self, hints) -> None:
        import torch

        with torch.no_grad():  # a plain tensor
            latents = self.inner.encode_latent_cond(hints)
            self.per_view = self.inner.model_patch.model.process_input_latent_image(latents).detach()
        self.inner.image = hints
        self.inner.encoded_image = self.per_view
        self.inner.encoded_image_size = (int(hints.shape[1]), int(hints.shape[2]))
        self.views = int(hints.shape[0])

    def __deepcopy__(self, memo):
        # the host deep-copies a MODEL's options on every clone: this holds the VAE and the model patch, which
        # must stay the objects the host has loaded, so clones share it
        return self

    def __call__(self, kwargs):
        img = kwargs.get("img")
        if self.per_view is None or img.shape[0] % self.views:
            raise ModelCompatibilityError(f"a batch of {img.shape[0]} is not a multiple of the {self.views} views "
                                          "whose control images the model patch holds")
        self.inner.encoded_image = self.per_view.to(img.device).repeat(img.shape[0] // self.views, 1, 1)
        return self.inner(kwargs)

    def to(self, device_or_dtype):
        import torch

        if isinstance(device_or_dtype, torch.device) and self.per_view is not None:
            self.per_view = self.per_view.to(device_or_dtype)
        return self

    def models(self):
        return self.inner.models()


def with_view_control_images(model, vae, hints=None):
    """``model`` with each of its model-patch controls replaced by a :class:`PerViewPatchControl` around the
    user's own patch (so the host keeps the patch model it loaded), given the views' ``hints`` (N, H, W, 3) now or
    later (:func:`set_view_control_images`); ``model`` itself when it has none."""
    controls = _one_image_controls(model)
    if not controls:
        return model
    originals = iter(controls)
    _log().info("GenesisTex: the model-patch control reads each view's depth in place of its one image")
    m = model.clone()
    to = m.model_options["transformer_options"] = dict(m.model_options["transformer_options"])
    to["patches"] = dict(to["patches"])
    to["patches"]["double_block"] = [PerViewPatchControl(next(originals), vae)
                                     if type(p).__name__ == "DiffSynthCnetPatch" else p
                                     for p in to["patches"]["double_block"]]
    if hints is not None:
        set_view_control_images(m, hints)
    return m


def set_view_control_images(model, hints) -> bool:
    """Give the :class:`PerViewPatchControl` patches of ``model`` the hints (N, H, W, 3); False when it has none."""
    controls = [p for p in _double_block_patches(model) if isinstance(p, PerViewPatchControl)]
    for control in controls:
        control.set_hints(hints)
    return bool(controls)
