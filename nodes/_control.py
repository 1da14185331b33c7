"""Depth control given to the host's model, one hint per view: a ControlNet attached to the conditionings (as
core ControlNetApplyAdvanced does, cond and uncond sharing one copy), or the control image a FLUX.1-Depth model
reads beside its latent. Imported only at run time."""

from __future__ import annotations

from ._latents import PerImageEncoder, encode_images
from ._model_checks import ModelCompatibilityError, vae_dimensions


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


def with_control_image(conditionings, vae, hints):
    """Copies of ``conditionings`` whose entries carry the VAE latents of ``hints`` (N, H, W, 3), one per view
    in view order, as the image a control-image model reads (``concat_latent_image``, as core
    InstructPixToPixConditioning gives it)."""
    latents = encode_images(vae, hints[..., :3].float())
    return [[[e, {**o, "concat_latent_image": latents}] for e, o in c] for c in conditionings]
