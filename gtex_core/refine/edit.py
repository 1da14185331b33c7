"""Local re-texturing: the region of a texture an edit may change, and keeping everything else.

An edit mask is a (T, T) float map in texel space (row 0 is v = 1), 1 where the texture may be repainted and 0
where the existing texture is kept, soft in between (ComfyUI's convention: a mask marks what is painted). It comes
from a MASK in UV space or from a mask drawn on one rendered view, lifted through R^-1 (:func:`lift_view_mask`),
then grown and feathered (:func:`grow_and_feather`). Sampling ties the kept part of every view to the existing
texture (:func:`known_views` feeds :class:`~.sampling.KnownContent`), and every stage ends with
:func:`keep_outside`, so texels with mask 0 come out bit-identical.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .. import render as grender
from ..errors import GTexError
from ..geometry import GTexMesh
from ..render.cameras import Camera


class EditError(GTexError):
    """Invalid edit inputs; the message names the input and the fix."""


def as_texel_mask(mask: torch.Tensor, size: int, name: str = "edit_mask") -> torch.Tensor:
    """A MASK (1, H, W) or (H, W) in [0, 1] -> (size, size) float32 (area-resampled when H, W differ)."""
    m = mask.detach().float().cpu()
    if m.ndim == 3 and m.shape[0] == 1:
        m = m[0]
    if m.ndim != 2:
        raise EditError(f"{name} must be one mask of shape (1, H, W), got {tuple(mask.shape)}; give one mask, "
                        "not a batch")
    if m.shape[0] != m.shape[1]:
        raise EditError(f"{name} is {m.shape[1]}x{m.shape[0]}; a texture-space mask is square (the texture's "
                        "size)")
    if m.shape[0] == 0:  # interpolate would fail with a bare RuntimeError
        raise EditError(f"{name} is empty: expected one square mask (1, T, T), e.g. (1, {size}, {size}) at the "
                        f"texture's size, got {tuple(mask.shape)}; connect a mask that holds pixels")
    if not bool(torch.isfinite(m).all()):
        raise EditError(f"{name} holds NaN or infinite values")
    if m.shape[0] != size:
        mode = "area" if m.shape[0] > size else "bilinear"
        kwargs = {} if mode == "area" else {"align_corners": False}
        m = F.interpolate(m[None, None], size=(size, size), mode=mode, **kwargs)[0, 0]
    return m.clamp(0, 1).contiguous()


def as_texture(texture: torch.Tensor, size: int, name: str = "texture") -> torch.Tensor:
    """An IMAGE (1, H, W, 3) or (H, W, 3) -> (size, size, 3) float32 in [0, 1] (area/bilinear resampled)."""
    t = texture.detach().float().cpu()
    if t.ndim == 4 and t.shape[0] == 1:
        t = t[0]
    if t.ndim != 3 or t.shape[-1] not in (3, 4) or t.shape[0] != t.shape[1] or t.shape[0] == 0:
        raise EditError(f"{name} must be one square texture (1, T, T, 3), e.g. (1, {size}, {size}, 3), got "
                        f"{tuple(texture.shape)}")
    t = t[..., :3]
    if not bool(torch.isfinite(t).all()):
        raise EditError(f"{name} holds NaN or infinite values; give colours in [0, 1]")
    if t.shape[0] != size:
        mode = "area" if t.shape[0] > size else "bilinear"
        kwargs = {} if mode == "area" else {"align_corners": False}
        t = F.interpolate(t.permute(2, 0, 1)[None], size=(size, size), mode=mode, **kwargs)[0].permute(1, 2, 0)
    return t.clamp(0, 1).contiguous()


def _blur(mask: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0:
        return mask
    radius = max(1, int(math.ceil(3 * sigma)))
    x = torch.arange(-radius, radius + 1, dtype=torch.float32)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    m = F.pad(mask[None, None], (radius, radius, radius, radius), mode="replicate")
    m = F.conv2d(m, k.reshape(1, 1, 1, -1))
    m = F.conv2d(m, k.reshape(1, 1, -1, 1))
    return m[0, 0]


def grow_and_feather(mask: torch.Tensor, grow: int = 0, feather: float = 0.0,
                     charts: torch.Tensor | None = None) -> torch.Tensor:
    """(T, T) edit mask -> (T, T): grown by ``grow`` texels (a max filter, so a drawn stroke covers its edges), then
    feathered outwards over about ``feather`` texels (the soft band lies outside the grown region: everything the
    mask covered stays fully editable). ``charts`` (T, T) bool limits the result to texels inside UV charts."""
    if grow < 0 or feather < 0 or not math.isfinite(feather):
        raise EditError(f"grow and feather must be >= 0, got {grow} and {feather}")
    m = mask.float()
    if grow > 0:
        m = F.max_pool2d(m[None, None], 2 * int(grow) + 1, stride=1, padding=int(grow))[0, 0]
    if feather > 0:
        # blur a copy grown by the feather's width, and never go below the grown mask itself
        width = max(1, int(round(feather)))
        wide = F.max_pool2d(m[None, None], 2 * width + 1, stride=1, padding=width)[0, 0]
        m = torch.maximum(m, _blur(wide, feather / 2.0))
    if charts is not None:
        m = m * charts.float()
    return m.clamp(0, 1)


def lift_view_mask(mesh: GTexMesh, camera: Camera, view_mask: torch.Tensor, texture_size: int) -> torch.Tensor:
    """A mask drawn on one rendered view (H, W) -> the (T, T) texel mask of the surface it covers.

    Each texel the view sees (the visibility test of R^-1: facing the camera, not occluded) takes the mask's value
    at its projection (bilinear); texels the view does not see get 0, so a stroke on the front never reaches the
    back of the mesh. Instances that share texels are each tested: a stroke on any of them marks the texels."""
    m = view_mask.detach().float().cpu()
    if m.ndim == 3 and m.shape[0] == 1:
        m = m[0]
    if m.ndim != 2:
        raise EditError(f"the view mask must be one mask (1, H, W), got {tuple(view_mask.shape)}")
    h, w = m.shape
    mesh.require_uvs("lifting a view mask into the texture")
    view = grender.view_geometry(mesh, camera, w, h)
    return grender.lift_to_texels(m[..., None], mesh, int(texture_size), view)[..., 0].clamp(0, 1)


def keep_outside(new: torch.Tensor, original: torch.Tensor, edit: torch.Tensor) -> torch.Tensor:
    """(T, T, C) textures and a (T, T) edit mask -> ``edit * new + (1 - edit) * original``: texels with mask 0
    are the original's exactly, mask 1 the new texture's, the feathered band a blend."""
    if new.shape != original.shape or new.shape[:2] != edit.shape:
        raise EditError(f"texture {tuple(new.shape)}, original {tuple(original.shape)} and edit mask "
                        f"{tuple(edit.shape)} must have the same size")
    e = edit.to(new.dtype)[..., None]
    out = torch.lerp(original.to(new.dtype), new, e)
    return torch.where(e == 0, original.to(new.dtype), out)


def view_keep_weights(views: list[grender.ViewGeometry], edit: torch.Tensor, downscale: int = 8) -> torch.Tensor:
    """Per-view weights of the kept texture at latent resolution: (N, 1, H/d, W/d), 1 where a latent pixel shows
    only kept surface, 0 on editable surface and on the background (which sampling leaves free)."""
    keep = (1.0 - edit.float())[..., None]
    maps = []
    for v in views:
        k = grender.render_texture(v, keep, 0.0)[..., 0]  # background 0
        maps.append(F.avg_pool2d(k[None, None], downscale)[0])
    return torch.stack(maps)


def known_views(views: list[grender.ViewGeometry], texture: torch.Tensor, background: float = 0.5) -> torch.Tensor:
    """The existing texture rendered into every view, (N, H, W, 3) (for the VAE to encode)."""
    return torch.stack([grender.render_texture(v, texture, background) for v in views])
