"""Masked, per-channel histogram matching (exact CDF matching), in RGB or CIE Lab.

kornia's ``contrib.histogram_matching`` takes no masks; the img2img epoch needs to match only the foreground of a
decoded view to the foreground of the rendering it came from (paper Sec. 3.4.2).

The mapping is the classic one (as in scikit-image): each distinct source value goes to the reference value at the
same cumulative frequency, interpolated linearly between the reference's distinct values. Equal source values map
to equal outputs; an image matched to itself is unchanged.
"""

from __future__ import annotations

import torch

from ..errors import GTexError

SPACES = ("rgb", "lab")


class ColorError(GTexError):
    """Invalid histogram-matching inputs; the message names the input and the fix."""


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """numpy.interp for 1-D increasing ``xp`` (clamped at the ends)."""
    if xp.numel() == 1:
        return fp.expand_as(x).clone()
    idx = torch.searchsorted(xp, x).clamp(1, xp.numel() - 1)
    x0, x1 = xp[idx - 1], xp[idx]
    y0, y1 = fp[idx - 1], fp[idx]
    t = ((x - x0) / (x1 - x0).clamp_min(1e-30)).clamp(0, 1)
    return y0 + t * (y1 - y0)


def match_channel(source: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """Match the values of 1-D ``source`` to the distribution of 1-D ``reference`` (float64 internally)."""
    s = source.double()
    r = reference.double()
    s_vals, s_inv, s_counts = torch.unique(s, return_inverse=True, return_counts=True)
    r_vals, r_counts = torch.unique(r, return_counts=True)
    s_q = torch.cumsum(s_counts, 0).double() / s.numel()
    r_q = torch.cumsum(r_counts, 0).double() / r.numel()
    return _interp(s_q, r_q, r_vals)[s_inv].to(source.dtype)


def _to_space(img: torch.Tensor, space: str) -> torch.Tensor:
    if space == "rgb":
        return img
    import kornia

    return kornia.color.rgb_to_lab(img.permute(0, 3, 1, 2).clamp(0, 1)).permute(0, 2, 3, 1)


def _from_space(img: torch.Tensor, space: str) -> torch.Tensor:
    if space == "rgb":
        return img
    import kornia

    return kornia.color.lab_to_rgb(img.permute(0, 3, 1, 2), clip=True).permute(0, 2, 3, 1)


def match_histograms(source: torch.Tensor, reference: torch.Tensor, source_mask: torch.Tensor | None = None,
                     reference_mask: torch.Tensor | None = None, space: str = "rgb") -> torch.Tensor:
    """Histogram-match ``source`` to ``reference`` per channel, image by image.

    Args:
        source: (B, H, W, C) images in [0, 1].
        reference: (B, H', W', C) or (1, H', W', C) (one reference for the whole batch).
        source_mask: optional (B, H, W) (or (1, H, W)); only these pixels change and define the source histogram.
        reference_mask: optional (B, H', W') (or (1, H', W')); the pixels that define the reference histogram.
        space: "rgb", or "lab" (CIE Lab; needs C = 3).
    Returns:
        (B, H, W, C); images whose source or reference mask is empty are returned unchanged.
    """
    if space not in SPACES:
        raise ColorError(f"colour space must be one of {SPACES}, got '{space}'")
    if source.ndim != 4 or reference.ndim != 4:
        raise ColorError(f"source and reference must be (B, H, W, C) images, got {tuple(source.shape)} and "
                         f"{tuple(reference.shape)}")
    b, h, w, c = source.shape
    if reference.shape[-1] != c:
        raise ColorError(f"source has {c} channels, reference {reference.shape[-1]}")
    if reference.shape[0] not in (1, b):
        raise ColorError(f"reference batch must be 1 or {b} (the source batch), got {reference.shape[0]}")
    if space == "lab" and c != 3:
        raise ColorError(f"Lab matching needs 3-channel images, got {c}")

    def mask_for(mask, img, name):
        if mask is None:
            return torch.ones(img.shape[:3], dtype=torch.bool, device=img.device)
        if mask.ndim != 3 or mask.shape[1:] != img.shape[1:3] or mask.shape[0] not in (1, img.shape[0]):
            raise ColorError(f"{name} must have shape ({img.shape[0]} or 1, {img.shape[1]}, {img.shape[2]}), got "
                             f"{tuple(mask.shape)}")
        return (mask > 0.5).expand(img.shape[0], -1, -1)

    sm = mask_for(source_mask, source, "source_mask")
    rm = mask_for(reference_mask, reference, "reference_mask")
    src = _to_space(source.float(), space)
    ref = _to_space(reference.float(), space)
    out = src.clone()
    changed = torch.zeros(b, dtype=torch.bool)
    for i in range(b):
        j = i if ref.shape[0] == b else 0
        if not bool(sm[i].any()) or not bool(rm[j].any()):
            continue
        changed[i] = True
        for ch in range(c):
            vals = src[i, ..., ch][sm[i]]
            out[i, ..., ch][sm[i]] = match_channel(vals, ref[j, ..., ch][rm[j]])
    result = _from_space(out, space)
    keep = ~changed.to(source.device)[:, None, None, None] | ~sm[..., None]
    return torch.where(keep, source.float(), result).to(source.dtype)
