"""How style consistency (paper Sec. 3.3.2) hooks into the host's UNet and VAE, for GTexStyleConsistency and the
samplers (which bound the VAE's attention memory with the same kernel).

- attention: an ``attn1_patch`` (chains with other packs' attn1 patches) that hands each self-attention the keys
  and values of the views in scope; the host's own attention kernel does the rest;
- group norm: every GroupNorm is replaced, through ``add_object_patch`` on the clone, by an instance of a subclass
  of the host's own GroupNorm class that shares the original's Parameter objects (LoRA, casting and low-VRAM
  offload keep working) and normalises over the views of each chunk;
- the chunk layout (N = batch // len(cond_or_uncond)) reaches the group norms through a model function wrapper
  that chains onto any wrapper already set;
- flow-matching transformers (FLUX, SD3) have neither attn1 nor GroupNorm: their joint attention goes
  through the host's attention override (``transformer_options["optimized_attention_override"]``, ComfyUI
  v0.3.64), which gives each view's image tokens the image tokens of the views in scope
  (:func:`~gtex_core.diffusion.consistency.joint_cross_view_attention`); a model function wrapper tells it how many of a
  call's tokens are the image's.
Nothing is patched globally and the upstream MODEL/VAE are never changed.
"""

from __future__ import annotations

import copy
import logging

import torch

from ..gtex_core import LOGGER_NAME
from ..gtex_core.diffusion import consistency as gcons
from . import _model_checks

log = logging.getLogger(LOGGER_NAME)
NODE = "GTexStyleConsistency"  # the node whose inputs these patches serve (error messages)
WHOLE_BATCH = -1


class ViewGrouping:
    """How many consecutive batch elements form one group of views, for the group norms of one patched model.
    ``views`` is set per model call (None outside a call; WHOLE_BATCH for the VAE)."""

    def __init__(self, views=None):
        self.views = views
        self.warned = False


def _cross_view_class(base, grouping: ViewGrouping):
    """A subclass of the host's GroupNorm class ``base`` whose instances normalise over the views of
    ``grouping``'s layout (one class per patched model and base class: the layout lives on the class)."""

    def forward(self, x):
        n = grouping.views
        if n == WHOLE_BATCH:
            n = x.shape[0]
        if n is None:
            if not grouping.warned:
                grouping.warned = True
                log.warning("cross-view group norm: no view layout for this call (another node replaced the "
                            "model function wrapper?); normalising per view")
            return base.forward(self, x)
        if n <= 1 or x.shape[0] % n:
            return base.forward(self, x)
        if getattr(self, "comfy_cast_weights", False) or getattr(self, "weight_function", None) or getattr(
                self, "bias_function", None):
            import comfy.ops  # casts/offloads and applies on-the-fly (low-VRAM LoRA) weight functions

            weight, bias = comfy.ops.cast_bias_weight(self, x)[:2]
        else:
            weight, bias = self.weight, self.bias
        return gcons.cross_view_group_norm(x, n, self.num_groups, weight, bias, self.eps)

    return type("CrossView" + base.__name__, (base,),
                {"forward": forward, "_gtex_cross_view": True, "_gtex_base": base, "_gtex_grouping": grouping})


def cross_view_norm(module, classes: dict, grouping: ViewGrouping):
    """A cross-view twin of a GroupNorm. The twin *shares the original's instance dictionary*: the same
    Parameter objects and the same host bookkeeping (cast flags, weight functions, patched-weight flags), so
    LoRA, casting and low-VRAM offload see one module. A twin of a twin is a twin of the original."""
    base = getattr(type(module), "_gtex_base", type(module))
    if base not in classes:
        classes[base] = _cross_view_class(base, grouping)
    cls = classes[base]
    twin = cls.__new__(cls)
    object.__setattr__(twin, "__dict__", module.__dict__)
    return twin


def _current(patcher, name):
    """The object at ``name`` as this patcher would load it (its own object patch, else the model's)."""
    import comfy.utils

    if name in patcher.object_patches:
        return patcher.object_patches[name]
    return comfy.utils.get_attr(patcher.model, name)


def make_attn1_patch(scope: str, scope_views: int):
    cache = {}

    def cross_view_attn1(n, context, value, extra_options):
        chunks = len(extra_options.get("cond_or_uncond", [0])) or 1
        views = gcons.views_per_chunk(n.shape[0], chunks)
        if views <= 1:
            return n, context, value
        if views not in cache:
            cache[views] = gcons.scope_indices(views, scope, scope_views)
        idx = cache[views]
        ctx = gcons.gather_views(context, views, idx)
        val = ctx if value is context else gcons.gather_views(value, views, idx)
        return n, ctx, val

    cross_view_attn1.gtex_cross_view = True
    return cross_view_attn1


#: The key of transformer_options that carries a call's image token count to the attention override.
IMAGE_TOKENS = "gtex_image_tokens"


def make_attention_override(scope: str, scope_views: int, previous=None):
    """The host's attention override for a transformer's joint attention: calls whose last tokens are the image's
    (:data:`IMAGE_TOKENS` set by the model function wrapper) attend across the views of each cond/uncond chunk;
    every other call (and a batch of one view) goes on to ``previous`` or the host's kernel unchanged."""
    cache = {}

    def host(func, *args, **kwargs):
        return previous(func, *args, **kwargs) if previous is not None else func(*args, **kwargs)

    def cross_view_attention(func, q, k, v, heads, *args, **kwargs):
        if args and args[0] is None and len(args) == 1:  # Qwen-Image gives its (absent) mask by position
            args = ()
        options = kwargs.get("transformer_options") or {}
        image = options.get(IMAGE_TOKENS)
        chunks = len(options.get("cond_or_uncond", [0])) or 1
        token_dim = 2 if kwargs.get("skip_reshape") else 1
        if image is None or args or kwargs.get("mask") is not None or q.shape[0] % chunks:
            return host(func, q, k, v, heads, *args, **kwargs)
        views = q.shape[0] // chunks
        if views <= 1 or q.shape[token_dim] < image or k.shape[token_dim] != q.shape[token_dim]:
            return host(func, q, k, v, heads, *args, **kwargs)
        if views not in cache:
            cache[views] = gcons.scope_indices(views, scope, scope_views)

        def attention(qq, kk, vv):
            return host(func, qq, kk, vv, heads, **kwargs)

        out_dim = 2 if kwargs.get("skip_output_reshape") else 1
        return gcons.joint_cross_view_attention(attention, q, k, v, views, int(image), cache[views], token_dim,
                                                out_dim, heads=int(heads))

    cross_view_attention.gtex_cross_view = True
    cross_view_attention.gtex_previous = previous
    return cross_view_attention


def _patch_transformer(model, attention: bool, scope: str, scope_views: int):
    """A clone of a flow-matching transformer MODEL with cross-view joint attention (group norm: it has none)."""
    import comfy.ldm.modules.attention as host_attention

    if not hasattr(host_attention, "wrap_attn"):
        raise _model_checks.ModelCompatibilityError(
            f"{NODE}: cross-view attention for {_model_checks.model_kind(model)} needs the attention override of "
            "ComfyUI v0.3.64 or newer (transformer_options['optimized_attention_override']); this ComfyUI has "
            "none. Update ComfyUI, or leave Style Consistency out of the graph for this model.")
    m = model.clone()
    if not attention:
        return m
    dm = _model_checks.diffusion_model_of(model, NODE)
    patch = getattr(dm, "patch_size", 2)
    patch = int(patch[-1] if isinstance(patch, (tuple, list)) else patch)
    m.model_options = copy.copy(m.model_options)
    to = m.model_options["transformer_options"] = dict(m.model_options.get("transformer_options", {}))
    previous = to.get("optimized_attention_override")
    if getattr(previous, "gtex_cross_view", False):  # patching a patched model again: replace our override
        previous = previous.gtex_previous
    to["optimized_attention_override"] = make_attention_override(scope, scope_views, previous)
    before = m.model_options.get("model_function_wrapper")
    if getattr(before, "gtex_image_tokens", False):
        before = before.gtex_previous
    warned: list[bool] = []

    def wrapper(apply_model, args):
        x = args["input"]
        c = dict(args["c"])
        # FLUX Kontext's and Qwen-Image-Edit's reference images add tokens after the image's: the count would not
        # say which are the view's, so such calls keep the model's own attention (with a warning once)
        if c.get("ref_latents") is None:
            c["transformer_options"] = {**c.get("transformer_options", {}),
                                        IMAGE_TOKENS: -(-x.shape[-2] // patch) * -(-x.shape[-1] // patch)}
        elif not warned:
            warned.append(True)
            log.warning("%s: reference-image conditioning (FLUX Kontext, Qwen-Image-Edit) adds image tokens of its "
                        "own; cross-view attention is left out for those calls", NODE)
        if before is not None:
            return before(apply_model, {**args, "c": c})
        return apply_model(x, args["timestep"], **c)

    wrapper.gtex_image_tokens = True
    wrapper.gtex_previous = before
    m.set_model_unet_function_wrapper(wrapper)
    return m


def is_cross_view_model(model) -> bool:
    """True for a MODEL patched by GTexStyleConsistency (cross-view attention, group norm or joint attention):
    the images of one model call attend to each other, so views painted together would not come out as alone."""
    opts = getattr(model, "model_options", None) or {}
    to = opts.get("transformer_options", None) or {}
    marked = [opts.get("model_function_wrapper"), to.get("optimized_attention_override"),
              *((to.get("patches", None) or {}).get("attn1_patch", []))]
    return any(getattr(p, "gtex_cross_view", False) for p in marked)


def patch_model(model, attention: bool = True, group_norm: bool = True, scope: str = "all", scope_views: int = 4):
    """A clone of MODEL with cross-view attention and/or group norm (a flow-matching transformer: cross-view
    joint attention, :func:`_patch_transformer`)."""
    if _model_checks.is_flow_model(model) and not _model_checks.is_unet(model):
        return _patch_transformer(model, attention, scope, scope_views)
    unet = _model_checks.unet_of(model, NODE)
    m = model.clone()
    if attention:
        patches = m.model_options.get("transformer_options", {}).get("patches", {}).get("attn1_patch", [])
        if any(getattr(p, "gtex_cross_view", False) for p in patches):
            # Patching a patched model again: drop our earlier patch instead of stacking a second one.
            m.model_options = copy.copy(m.model_options)
            to = m.model_options["transformer_options"] = dict(m.model_options["transformer_options"])
            to["patches"] = dict(to["patches"])
            to["patches"]["attn1_patch"] = [p for p in patches if not getattr(p, "gtex_cross_view", False)]
        m.set_model_attn1_patch(make_attn1_patch(scope, scope_views))
    if group_norm:
        grouping = ViewGrouping()
        classes = {}
        names = [name for name, mod in unet.named_modules() if isinstance(mod, torch.nn.GroupNorm)]
        for name in names:
            key = "diffusion_model." + name
            m.add_object_patch(key, cross_view_norm(_current(m, key), classes, grouping))
        previous = m.model_options.get("model_function_wrapper")
        if getattr(previous, "gtex_cross_view", False):
            previous = previous.gtex_previous

        def wrapper(apply_model, args):
            grouping.views = gcons.views_per_chunk(args["input"].shape[0], len(args.get("cond_or_uncond", [0])) or 1)
            try:
                if previous is not None:
                    return previous(apply_model, args)
                return apply_model(args["input"], args["timestep"], **args["c"])
            finally:
                grouping.views = None

        wrapper.gtex_cross_view = True
        wrapper.gtex_previous = previous
        m.set_model_unet_function_wrapper(wrapper)
    return m


def _is_mid_attention(name: str, module) -> bool:
    """The VAE's mid-block attention: SD's ``mid.attn_1``, or Wan 2.1's ``middle.1`` (Qwen-Image's VAE), both
    with a (B, C, H, W) kernel in ``optimized_attention`` (Wan's frames folded into the batch)."""
    last = name.rsplit(".", 2)[-2:]
    return hasattr(module, "optimized_attention") and (name.endswith("mid.attn_1") or (
        len(last) == 2 and last[0] == "middle" and last[1].isdigit()))


def patch_vae(vae, decoder: bool = True, encoder: bool = False, attention: bool = True, group_norm: bool = True):
    """A copy of VAE whose decoder (and optionally encoder) shares statistics and mid-block attention across the
    whole batch (GenesisTex decodes the N views as one batch)."""
    first = getattr(vae, "first_stage_model", None)
    if first is None or not hasattr(vae, "patcher"):
        raise _model_checks.ModelCompatibilityError(f"{NODE}: the VAE input is a {type(vae).__name__} without a "
                                              "first-stage model; connect an SD/SDXL VAE.")
    if encoder and _model_checks.vae_dimensions(vae) == 3:
        log.warning("%s: a video VAE (Wan 2.1's, Qwen-Image's) encodes each view as a clip of its own, so its "
                    "encoder cannot share statistics across the views; vae_encoder has no effect on it", NODE)
    parts = [p for p, on in (("decoder.", decoder), ("encoder.", encoder)) if on]
    new = copy.copy(vae)
    new.patcher = vae.patcher.clone()
    new.gtex_cross_view = bool(parts)  # decode_views keeps its batch whole
    grouping = ViewGrouping(WHOLE_BATCH)
    classes = {}
    found = 0
    for name, mod in first.named_modules():
        if not any(name.startswith(p) for p in parts):
            continue
        if group_norm and isinstance(mod, torch.nn.GroupNorm):
            new.patcher.add_object_patch(name, cross_view_norm(_current(new.patcher, name), classes, grouping))
            found += 1
        if attention and _is_mid_attention(name, mod):
            key = name + ".optimized_attention"
            kernel = _current(new.patcher, key)
            kernel = getattr(kernel, "gtex_kernel", kernel)

            def joint(q, k, v, kernel=kernel):
                return gcons.joint_spatial_attention(kernel, q, k, v, q.shape[0])

            joint.gtex_kernel = kernel
            new.patcher.add_object_patch(key, joint)
            found += 1
    if parts and not found:
        raise _model_checks.ModelCompatibilityError(f"{NODE}: found no group norm or mid-block attention in the VAE "
                                              f"({type(first).__name__}); it cannot be made cross-view.")
    return new


def bounded_attention_vae(vae):
    """A copy of ``vae`` whose encoder and decoder mid-block attention keep their scores within
    :data:`~gtex_core.diffusion.consistency.JOINT_ATTENTION_SCORE_BUDGET` (query chunks above it; the host's kernel
    below).

    The host's CPU kernel sizes its slices by the free memory it sees: a 1024x2048 inpainting view (32768 latent
    tokens) then holds ~11 GB of scores at once, and a process beside it can push the machine out of memory.
    The upstream VAE is never changed; a VAE that is already bounded (or cross-view) keeps its kernels.
    """
    first = getattr(vae, "first_stage_model", None)
    if first is None or not hasattr(vae, "patcher") or getattr(vae, "gtex_bounded_attention", False):
        return vae
    new = None
    for name, mod in first.named_modules():
        if not _is_mid_attention(name, mod):
            continue
        key = name + ".optimized_attention"
        holder = new.patcher if new is not None else vae.patcher
        kernel = _current(holder, key)
        if key in holder.object_patches and getattr(kernel, "gtex_kernel", None) is not None:
            continue  # this VAE's own joint kernel: bounded already
        # another copy's kernel may be live on the shared module (its patcher is loaded): take what it wraps
        kernel = getattr(kernel, "gtex_kernel", kernel)
        if new is None:
            new = copy.copy(vae)
            new.patcher = vae.patcher.clone()

        def bounded(q, k, v, kernel=kernel):
            return gcons.joint_spatial_attention(kernel, q, k, v, 1)

        bounded.gtex_kernel = kernel
        new.patcher.add_object_patch(key, bounded)
    if new is None:
        return vae
    new.gtex_bounded_attention = True
    return new
