"""The refinement's canvases (paper Sec. 3.4): the inpainting canvas layouts ([reference | view], its halves
scaled or a region of the view), the regions of a view worth a diffusion, and the image resizing, cropping and
pasting they need. Split from :mod:`.refine`, whose epochs use them; ``refine`` re-exports every name.
"""

from __future__ import annotations

import torch

from ..errors import GTexError


class RefineError(GTexError):
    """Invalid refinement inputs; the message names the input and the fix."""


#: Inpainting canvas layouts: the scale of each half ([reference | view]) against the view size. "paper" is the
#: paper's (512 x 1024 for SD1.5's 512² views, twice the area the model was trained on); "compact" scales the
#: canvas to the view's own area (about 360 x 720), nearer the model's native size, at the cost of painting at
#: 0.7x the view's resolution. "region" paints only the part of the view around its blank area, at the view's
#: own resolution (:func:`paint_region`), beside the whole reference fitted into that size (:func:`fit_image`);
#: a view whose region would not be smaller than the compact canvas gets the compact one (its scale, here).
CANVAS_LAYOUTS = {"paper": 1.0, "compact": 0.5 ** 0.5, "region": 0.5 ** 0.5}
#: The smallest region, as a share of the view's width and height: the model keeps some of the object around
#: the patch (and SD its working size).
REGION_MIN_SHARE = 0.5


#: Regions are multiples of this many pixels: 2 x 2 latent patches for the flow transformers (a latent of odd
#: size is padded by wrapping its opposite edge in), whole latent pixels for SD.
REGION_STEP = 16


def _round_up(value: float) -> int:
    return int(-(-int(value) // REGION_STEP) * REGION_STEP)


def content_region(mask: torch.Tensor, max_area: int, margin: int | None = None
                   ) -> tuple[int, int, int, int] | None:
    """(x, y, width, height) of the part of a view worth a diffusion: the box around ``mask`` (H, W)'s nonzero
    pixels (an inpainting view's blurred blank area, an img2img view's foreground) grown by ``margin`` pixels of
    context on each side (default 1/16 of the view's larger side, at least 8), at least
    :data:`REGION_MIN_SHARE` of the view each way, in multiples of :data:`REGION_STEP` (or the view's side) and
    inside the view.
    None when the mask is empty or the region's area would not be below ``max_area`` (paint the whole view)."""
    if mask.ndim != 2:
        raise RefineError(f"a region's mask must be (H, W), got {tuple(mask.shape)}")
    height, width = int(mask.shape[0]), int(mask.shape[1])
    ys, xs = torch.nonzero(mask > 0, as_tuple=True)
    if ys.numel() == 0:
        return None
    margin = max(8, max(width, height) // 16) if margin is None else int(margin)

    def side(lo: int, hi: int, size: int) -> tuple[int, int]:
        length = min(size, max(_round_up(hi - lo + 1 + 2 * margin), _round_up(size * REGION_MIN_SHARE)))
        start = min(max(0, (lo + hi + 1) // 2 - length // 2), size - length)
        return start, length

    x, w = side(int(xs.min()), int(xs.max()), width)
    y, h = side(int(ys.min()), int(ys.max()), height)
    return None if w * h >= max_area else (x, y, w, h)


def paint_region(mask: torch.Tensor, layout: str = "region") -> tuple[int, int, int, int] | None:
    """The region the "region" inpainting canvas paints (:func:`content_region` of the blurred blank ``mask``),
    or None (paint the compact canvas) when it would not be smaller than the compact canvas's view half, or for
    another ``layout``."""
    if layout != "region":
        return None
    cw, ch = canvas_half_size(int(mask.shape[1]), int(mask.shape[0]), "compact")
    return content_region(mask, cw * ch)


def grow_region(region: tuple[int, int, int, int], width: int, height: int, view_width: int, view_height: int
                ) -> tuple[int, int, int, int]:
    """``region`` (x, y, w, h) grown to ``width`` x ``height`` (at least its own size, at most the view's) around
    its centre, inside the view: it still holds the whole region (the mask and its context), with more context
    around it. Regions of several views painted in one model call are grown to one size."""
    x, y, w, h = (int(v) for v in region)
    if not (w <= width <= view_width and h <= height <= view_height):
        raise RefineError(f"cannot grow a {w}x{h} region to {width}x{height} inside a {view_width}x{view_height} view")

    def start(lo: int, length: int, new: int, size: int) -> int:
        return min(max(lo + length // 2 - new // 2, max(0, lo + length - new)), min(lo, size - new))

    return start(x, w, width, view_width), start(y, h, height, view_height), int(width), int(height)


def shared_regions(regions: list, limit_area: int) -> list[int]:
    """Which of ``regions`` ((x, y, w, h) or None: the whole canvas) can share a model call with the first: those
    of its kind (None with None), regions while the box holding all of them (their largest width and height)
    stays below ``limit_area`` pixels. Returns their positions; grow them with :func:`grow_region` to
    :func:`common_size`."""
    if not regions:
        return []
    if regions[0] is None:
        return [k for k, r in enumerate(regions) if r is None]
    kept, width, height = [0], regions[0][2], regions[0][3]
    for k, r in enumerate(regions[1:], start=1):
        if r is not None and max(width, r[2]) * max(height, r[3]) < limit_area:
            kept.append(k)
            width, height = max(width, r[2]), max(height, r[3])
    return kept


def common_size(regions: list) -> tuple[int, int]:
    """(width, height): the largest width and height of ``regions`` (none None), the size they share."""
    return max(int(r[2]) for r in regions), max(int(r[3]) for r in regions)


def batch_regions(regions: list, limit_area: int, view_width: int, view_height: int) -> tuple[list[int], list]:
    """The canvases one model call paints a batch of views on, from each view's own ``regions`` ((x, y, w, h), or
    None: the canvas any view can be painted on, inpainting's compact one, img2img's whole view). Returns the
    positions of the views it takes and their regions.

    A batch with a None view paints every view that way (a call saved costs more than a region's smaller area
    saves). Otherwise it takes the regions that :func:`shared_regions` keeps under ``limit_area`` (inpainting: the
    compact canvas's half), grown to their :func:`common_size` (:func:`grow_region`); the others wait for a later
    batch."""
    if None in regions:
        return list(range(len(regions))), [None] * len(regions)
    kept = shared_regions(regions, limit_area)
    chosen = [regions[k] for k in kept]
    if len(chosen) > 1:
        width, height = common_size(chosen)
        chosen = [grow_region(r, width, height, view_width, view_height) for r in chosen]
    return kept, chosen


def paste_region(view: torch.Tensor, patch: torch.Tensor, region: tuple[int, int, int, int] | None) -> torch.Tensor:
    """``view`` (H, W, C) with ``patch`` (h, w, C) written at ``region`` (x, y, w, h); the patch itself when
    ``region`` is None (it was the whole view)."""
    if region is None:
        return patch
    x, y, w, h = region
    if tuple(patch.shape[:2]) != (h, w):
        raise RefineError(f"the model returned a {patch.shape[1]}x{patch.shape[0]} region, expected {w}x{h}")
    out = view.clone()
    out[y:y + h, x:x + w] = patch.to(out.dtype)
    return out


def fit_image(image: torch.Tensor, width: int, height: int, fill: float) -> torch.Tensor:
    """(H, W, C) -> (height, width, C): scaled to fit with its aspect kept, centred, the rest ``fill``."""
    scale = min(width / image.shape[1], height / image.shape[0])
    w, h = max(1, min(width, round(image.shape[1] * scale))), max(1, min(height, round(image.shape[0] * scale)))
    out = torch.full((height, width, image.shape[2]), float(fill), dtype=image.dtype, device=image.device)
    x, y = (width - w) // 2, (height - h) // 2
    out[y:y + h, x:x + w] = resize_image(image, w, h)
    return out


def crop_region(image: torch.Tensor, region: tuple[int, int, int, int] | None) -> torch.Tensor:
    """The part of ``image`` (H, W, ...) inside ``region`` (x, y, w, h); the image itself when None."""
    if region is None:
        return image
    x, y, w, h = region
    return image[y:y + h, x:x + w]


def canvas_half_size(width: int, height: int, layout: str) -> tuple[int, int]:
    """(width, height) of each half of the inpainting canvas for views of ``width`` x ``height``: scaled, then
    rounded down to multiples of 8 (the latent grid), so "compact" never exceeds the view's area."""
    if layout not in CANVAS_LAYOUTS:
        raise RefineError(f"unknown canvas layout {layout!r}; expected one of {list(CANVAS_LAYOUTS)}")
    scale = CANVAS_LAYOUTS[layout]
    return (max(8, int(width * scale / 8) * 8), max(8, int(height * scale / 8) * 8))


def resize_image(image: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """(H, W, C) -> (height, width, C), bilinear (antialiased when shrinking); unchanged at the same size."""
    if tuple(image.shape[:2]) == (height, width):
        return image
    x = image.float().movedim(-1, 0)[None]
    out = torch.nn.functional.interpolate(x, size=(height, width), mode="bilinear", align_corners=False,
                                          antialias=bool(height < image.shape[0] or width < image.shape[1]))
    return out[0].movedim(0, -1).to(image.dtype)


def side_by_side(left: torch.Tensor, right: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """[left | right], each half resized on its own (nothing bleeds across the seam): (height, 2 width, C)."""
    return torch.cat([resize_image(left, width, height), resize_image(right, width, height)], dim=1)
