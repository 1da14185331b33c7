"""Texture refinement (paper Sec. 3.4): the reference-based inpainting epoch and the img2img epoch.

Both loops are host-agnostic: the diffusion model enters as a callable that takes one :class:`PaintRequest` (which
view, its camera, image, mask and depth hint) and returns the painted image, so tests drive them with analytic
"models" and the nodes with the user's checkpoint. The canvases and regions they paint are :mod:`.refine_canvas`
(re-exported here).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import render as grender
from ..geometry import GTexMesh
from ..render.cameras import Camera, CameraSet
from . import color as gcolor
from . import view_batches as gbatch
from .canvas import CANVAS_LAYOUTS as CANVAS_LAYOUTS
from .canvas import REGION_MIN_SHARE as REGION_MIN_SHARE
from .canvas import REGION_STEP as REGION_STEP
from .canvas import RefineError as RefineError
from .canvas import (
    batch_regions,
    canvas_half_size,
    content_region,
    crop_region,
    fit_image,
    paint_region,
    paste_region,
    resize_image,
    side_by_side,
)
from .canvas import common_size as common_size
from .canvas import grow_region as grow_region
from .canvas import shared_regions as shared_regions


def check_texture(texture: torch.Tensor, coverage: torch.Tensor | None = None) -> int:
    """Validate a (T, T, 3) texture and optional (T, T) coverage; return T."""
    if texture.ndim != 3 or texture.shape[-1] != 3:
        raise RefineError(f"texture must have shape (T, T, 3), got {tuple(texture.shape)}")
    if texture.shape[0] != texture.shape[1]:
        raise RefineError(f"texture must be square (the UV layout is square), got {texture.shape[1]}x"
                          f"{texture.shape[0]}; resize it to T x T")
    if coverage is not None and tuple(coverage.shape) != tuple(texture.shape[:2]):
        raise RefineError(f"coverage mask is {tuple(coverage.shape)} but the texture is {tuple(texture.shape[:2])}; "
                          "connect the coverage that belongs to this texture")
    return int(texture.shape[0])


def blur_mask(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """(H, W) mask -> (H, W) soft mask: 1 on the mask, a Gaussian falloff (sigma = radius / 2) outside."""
    if radius <= 0:
        return mask.float()
    import kornia

    k = 2 * int(radius) + 1
    blurred = kornia.filters.gaussian_blur2d(mask.float()[None, None], (k, k), (radius / 2.0, radius / 2.0))[0, 0]
    return torch.maximum(mask.float(), blurred.clamp(0, 1))


def blank_pixels(view: grender.ViewGeometry, coverage: torch.Tensor, seen: torch.Tensor) -> torch.Tensor:
    """(H, W) bool: foreground pixels showing texels that are not painted yet and that this view can paint
    (``seen``: the view's visible texels). Silhouette slivers no view can paint do not count as blank, so the
    epoch does not spend iterations on them."""
    paintable = (seen & ~coverage).float()[..., None]
    return view.mask & (grender.render_texture(view, paintable, background=0.0)[..., 0] >= 0.5)


@dataclass(frozen=True)
class PaintRequest:
    """One view a refinement epoch hands to the model.

    Attributes:
        index: the view's index in the epoch's camera set.
        camera: that view's camera.
        image: (H, W', 3) what to repaint: the rendering (img2img, W' = W), or reference | rendering (inpainting,
            W' = 2W, the reference on the left; with the "compact" canvas both halves are scaled, see
            :func:`canvas_half_size`).
        mask: (H, W') where to paint (inpainting: the blurred blank area, 0 on the reference half; img2img: the
            view's foreground).
        hint: (H, W') depth hint of the same layout (near = 1, background = 0), for a depth ControlNet.
        reference: the reference view's camera (inpainting) or None.
        region: (x, y, width, height) of the view that the canvas's view half shows at the view's resolution
            (the "region" canvas, :func:`paint_region`), or None: the whole view.
    """

    index: int
    camera: Camera
    image: torch.Tensor
    mask: torch.Tensor
    hint: torch.Tensor
    reference: Camera | None = None
    region: tuple[int, int, int, int] | None = None


@dataclass
class InpaintIteration:
    """What one inpainting iteration did (for inspection and tests)."""

    view: int
    blank_pixels: int
    model_input: torch.Tensor  # (H, 2W, 3) reference | rendering
    mask: torch.Tensor  # (H, 2W) 0 on the reference half
    hint: torch.Tensor  # (H, 2W)
    result: torch.Tensor  # (H, 2W, 3) the model's output
    painted_texels: int
    batch: int = 1  # views painted in the same model call
    batch_start: bool = True  # the first view of its batch
    painted_view: torch.Tensor | None = None  # (H, W, 3) the view as painted (before the colour match)


@dataclass(frozen=True)
class SkippedView:
    """A view the inpainting epoch did not paint: its blank area was below ``min_blank`` of its foreground."""

    view: int
    blank_pixels: int
    blank_share: float  # of the view's foreground


@dataclass
class InpaintOutcome:
    """What an inpainting epoch did: the texture, the grown coverage, its iterations and the views it skipped."""

    texture: torch.Tensor  # (T, T, 3)
    coverage: torch.Tensor  # (T, T) bool
    iterations: list[InpaintIteration]  # in painting order
    skipped: list[SkippedView]
    texels_left: int = 0  # blank texels only skipped views see: the surface fill colours them


def match_patch_colour(result: torch.Tensor, image: torch.Tensor, mask: torch.Tensor,
                       excluded: torch.Tensor, min_pixels: int = 16) -> torch.Tensor:
    """Shift a freshly painted patch's colour to its painted surroundings.

    The ring where the blurred ``mask`` is between 0 and 1 outside ``excluded`` (the blank area and the
    background) shows painted texture in ``image`` and the model's version of it in ``result``; their mean
    difference per channel (the model's and the VAE's colour drift) is taken off ``result`` in proportion to the
    mask. result, image (H, W, 3); mask (H, W) in [0, 1]; excluded (H, W) bool. Unchanged when the ring has
    fewer than ``min_pixels`` pixels."""
    ring = (mask > 0) & (mask < 1) & ~excluded
    if int(ring.sum()) < min_pixels:
        return result
    offset = result[ring].mean(0) - image[ring].mean(0)
    return (result - offset * mask[..., None]).clamp(0, 1)


def batch_limit(paint_fn, image_shape, count: int) -> int | None:
    """How many views of ``image_shape`` (H, W') ``paint_fn`` can take in one call (its ``batch_limit``, the
    host's memory), or None for no limit (a painter without one)."""
    limit = getattr(paint_fn, "batch_limit", None)
    return None if limit is None else max(1, int(limit(tuple(image_shape), int(count))))


def paint_views(paint_fn, requests: list[PaintRequest]) -> list[torch.Tensor]:
    """The model's results for ``requests``, in order: one batched call when ``paint_fn`` has ``paint_batch``
    (the host's painter sizes the batches to its memory), else one call per request."""
    batch = getattr(paint_fn, "paint_batch", None)
    if batch is not None and len(requests) > 1:
        results = list(batch(requests))
        if len(results) != len(requests):
            raise RefineError(f"the model painted {len(results)} views for a batch of {len(requests)}")
        return results
    return [paint_fn(r) for r in requests]


@dataclass
class _InpaintView:
    """One view of an inpainting batch, prepared from the texture at the batch's start."""

    index: int
    blank: torch.Tensor  # (H, W) bool
    image: torch.Tensor  # (H, W, 3) the rendering
    mask: torch.Tensor  # (H, W) the blurred blank mask
    request: PaintRequest


def inpaint_epoch(mesh: GTexMesh, cameras: CameraSet, texture: torch.Tensor, coverage: torch.Tensor,
                  reference: Camera, inpaint_fn, blur_radius: int = 8, background: float = 1.0,
                  on_iteration=None, device=None, match_colours: bool = True,
                  blend: bool = True, layout: str = "paper", min_blank: float = 0.0,
                  overlap: float | None = None) -> InpaintOutcome:
    """Reference-based inpainting over ``cameras`` (paper: the 13-view inpainting set).

    Each iteration takes the remaining view with the largest blank area, renders the current texture, blurs the
    blank mask, and calls ``inpaint_fn(PaintRequest) -> (H, 2W, 3)`` with the reference view's rendering
    concatenated on the left of the view to inpaint (image, depth hint and mask alike; the mask is 0 on the
    reference half, so it is kept). The blank texels the view sees take the new paint (Eq. 8); painted texels
    within the blurred mask's falloff (``blur_radius`` pixels) blend into it by the mask's value, so the patch
    has no hard edge; painted texels further away never change. With ``match_colours`` the patch's colour is
    first shifted to its painted surroundings (:func:`match_patch_colour`); ``blend`` off writes the blank
    texels only (the hard edge, for comparisons). Stops early when no view shows a blank pixel. ``device``: where
    the geometry and the texture live during the epoch (the model's device; :func:`render.geometry_device` falls
    back to the CPU); the model sees images there, and the results come back on the texture's device. ``layout``
    (:data:`CANVAS_LAYOUTS`): the canvas the model paints, each half :func:`canvas_half_size`; the model's output
    is scaled back to the view size before it is written ("region": each view's own region at its resolution,
    :func:`paint_region`, written back in place; the regions of a batch are grown to its largest
    while that stays under the compact canvas, and a batch with a compact view paints all of its views on the
    compact canvas: :func:`batch_regions`).
    ``min_blank`` (a share of the view's foreground, in
    [0, 1)): a view whose blank area is smaller is not painted (a full diffusion for a few texels); what it would
    have painted is left to the surface fill that ends the stage (:func:`stages.finish`), and the outcome counts
    those texels. Blank areas only shrink as the epoch goes on, so a view below the threshold stays below it.
    The reference is rendered once, from the texture the epoch starts with. ``overlap``: None paints one view
    per model call; a share in [0, 1] paints the largest view together with the later ones that do not interact
    with it (:func:`view_batches.independent_group`; 0: none of them touch what another reads or writes, so the
    batch is the same as painting them in turn on the same canvases), through ``inpaint_fn.paint_batch`` when it has one
    (:func:`paint_views`), at most ``inpaint_fn.batch_limit`` views at a time (:func:`batch_limit`; 1 paints
    the views in the sequential order).

    Returns the texture, the grown coverage, the iterations and the skipped views (:class:`InpaintOutcome`).
    """
    size = check_texture(texture, coverage)
    if len(cameras) == 0:
        raise RefineError("the inpainting camera set is empty")
    if not 0.0 <= min_blank < 1.0:  # also refuses NaN
        raise RefineError(f"min_blank must be a share of the view in [0, 1), got {min_blank}")
    cw, ch = canvas_half_size(cameras.width, cameras.height, layout)
    home = texture.device
    dev = grender.geometry_device(device)
    texture = texture.to(dev, copy=True)
    coverage = coverage.to(dev, copy=True).bool()
    w, h = cameras.width, cameras.height
    views = [grender.view_geometry(mesh, cam, w, h, dev) for cam in cameras]
    seen = [grender.instance_texel_view(mesh, size, v, dev) for v in views]
    ref_view = grender.view_geometry(mesh, reference, w, h, dev)
    ref_hint = grender.depth_hint(ref_view)
    # the reference is the sampled texture's look (a sampling view, painted before the epoch): rendered once, so
    # no view's patch reaches it and views painted together see the same condition as views painted in turn
    ref_image = grender.render_texture(ref_view, texture, background)
    footprints: dict[int, torch.Tensor] = {}  # only computed when batching
    remaining = list(range(len(cameras)))
    foreground = [max(1, int(v.mask.sum())) for v in views]
    iterations: list[InpaintIteration] = []
    skipped: list[SkippedView] = []

    def prepare(i: int, blank: torch.Tensor, mask: torch.Tensor, region) -> _InpaintView:
        image = grender.render_texture(views[i], texture, background)
        view_hint = grender.depth_hint(views[i])
        half_w, half_h = (cw, ch) if region is None else region[2:]  # a region: at the view's resolution
        image_half, mask_half, hint_half = (crop_region(t, region) for t in (image, mask, view_hint))
        ref_half, ref_hint_half = ref_image, ref_hint
        if region is not None:  # the whole reference beside the region, its aspect kept
            ref_half = fit_image(ref_image, half_w, half_h, background)
            ref_hint_half = fit_image(ref_hint[..., None], half_w, half_h, 0.0)[..., 0]
        model_input = side_by_side(ref_half, image_half, half_w, half_h)
        full_mask = side_by_side(torch.zeros_like(mask_half)[..., None], mask_half[..., None].float(), half_w,
                            half_h)[..., 0]
        hint = side_by_side(ref_hint_half[..., None], hint_half[..., None], half_w, half_h)[..., 0]
        return _InpaintView(i, blank, image, mask, PaintRequest(i, cameras[i], model_input, full_mask, hint,
                                                                reference, region))

    def access(i: int, mask: torch.Tensor) -> gbatch.TexelAccess:
        """What painting view i reads (its rendering) and may write (its blank texels and, blending, the
        painted ones under the blurred mask)."""
        if i not in footprints:
            footprints[i] = gbatch.texel_footprint(views[i], size)
        tv = seen[i]
        writes = tv.visible & ~coverage
        if blend:
            soft = grender.inverse_render(mask[..., None].float(), tv)[..., 0]
            writes |= tv.visible & (soft > 0)
        return gbatch.TexelAccess(footprints[i], writes)

    while remaining:
        blanks = {i: blank_pixels(views[i], coverage, seen[i].visible) for i in remaining}
        counts = {i: int(blanks[i].sum()) for i in remaining}
        for i in list(remaining):
            share = counts[i] / foreground[i]
            if 0 < share < min_blank:
                skipped.append(SkippedView(i, counts[i], share))
                remaining.remove(i)
        order = [i for i in sorted(remaining, key=lambda i: (-counts[i], i)) if counts[i] > 0]
        if not order:
            break
        masks = _Lazy(lambda i, blanks=blanks: blur_mask(blanks[i], blur_radius))  # per view, computed once
        if overlap is None:
            group = order[:1]
        else:
            limit = batch_limit(inpaint_fn, (ch, 2 * cw), len(order))
            group = gbatch.independent_group(order, _Lazy(lambda i, masks=masks: access(i, masks[i])), overlap,
                                             limit)
        # one model call takes canvases of one size (batch_regions); a region that does not fit the batch's
        # waits for a later one (it does not interact with this one, so the result is the same)
        kept, chosen = batch_regions([paint_region(masks[i], layout) for i in group], cw * ch, w, h)
        group = [group[k] for k in kept]
        regions = dict(zip(group, chosen))
        batch = [prepare(i, blanks[i], masks[i], regions[i]) for i in group]
        results = paint_views(inpaint_fn, [b.request for b in batch])
        for b, result in zip(batch, results):
            model_input = b.request.image
            if result.shape != model_input.shape:
                raise RefineError(f"the inpainting model returned {tuple(result.shape)}, "
                                  f"expected {tuple(model_input.shape)}")
            result = result.to(dev)
            tv = seen[b.index]
            new = tv.visible & ~coverage
            half = result[:, result.shape[1] // 2:].float()
            if b.request.region is None:
                painted_view = resize_image(half, w, h)
            else:  # the region painted at the view's resolution; the rest of the view as it was
                painted_view = paste_region(b.image.float(), half, b.request.region)
            as_painted = painted_view
            if match_colours:
                painted_view = match_patch_colour(painted_view, b.image, b.mask, b.blank | ~views[b.index].mask)
            baked = grender.inverse_render(painted_view, tv)
            # blank texels take the new paint; painted ones within the blurred mask's falloff blend into it (the
            # paper's smooth transition); painted texels outside it never change
            soft = grender.inverse_render(b.mask[..., None].float(), tv)[..., 0].clamp(0, 1)
            weight = torch.where(new, torch.ones_like(soft), soft * tv.visible if blend else torch.zeros_like(soft))
            texture = texture * (1 - weight[..., None]) + baked.to(texture.dtype) * weight[..., None]
            coverage |= new
            it = InpaintIteration(b.index, counts[b.index], model_input.to(home), b.request.mask.to(home),
                                  b.request.hint.to(home), result.to(home), int(new.sum()), len(batch),
                                  b is batch[0], as_painted.to(home))
            iterations.append(it)
            remaining.remove(b.index)
            if on_iteration is not None:
                on_iteration(it)
    left = torch.zeros_like(coverage)
    for skip in skipped:
        left |= seen[skip.view].visible
    left &= ~coverage
    return InpaintOutcome(texture.to(home), coverage.to(home), iterations, skipped, int(left.sum()))


class _Lazy(dict):
    """A mapping that computes a missing value from its key (so a batch only measures the views it looks at)."""

    def __init__(self, compute):
        super().__init__()
        self._compute = compute

    def __missing__(self, key):
        value = self[key] = self._compute(key)
        return value


def similarity_update(texture: torch.Tensor, baked: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Eq. 9: T (1 - R^-1(N)) + R^-1(x') R^-1(N). texture/baked (T, T, C), weight (T, T) in [0, 1]."""
    w = weight.clamp(0, 1)[..., None].to(texture.dtype)
    return texture * (1 - w) + baked.to(texture.dtype) * w


def img2img_epoch(mesh: GTexMesh, cameras: CameraSet, texture: torch.Tensor, img2img_fn,
                  histogram_matching: bool = True, space: str = "rgb", background: float = 1.0,
                  on_iteration=None, device=None, overlap: float | None = None, crop: bool = False,
                  ) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The img2img epoch over ``cameras`` (paper: the 8-view img2img set), in camera order.

    ``img2img_fn(PaintRequest) -> (H, W, 3)`` re-generates a rendering of the current texture (the request's mask
    is the view's foreground); its foreground is histogram-matched to the rendering (the VAE's colour drift) and
    written back weighted by the view similarity (Eq. 9). ``device`` as in :func:`inpaint_epoch`. ``overlap`` as
    there: consecutive views that do not interact (what one writes, weight > 0, the next ones neither read nor
    write) are painted in one batch. ``crop``: the model repaints only the part of each view around the object
    (:func:`content_region` of its foreground) at the view's resolution, not the background around it; the
    parts of a batch are grown to its largest (the whole view when one of them is). Returns the texture and the
    refined views, whole (on the texture's device).
    """
    size = check_texture(texture)
    if len(cameras) == 0:
        raise RefineError("the img2img camera set is empty")
    home = texture.device
    dev = grender.geometry_device(device)
    texture = texture.to(dev, copy=True)
    views = [grender.view_geometry(mesh, cam, cameras.width, cameras.height, dev) for cam in cameras]
    seen: dict[int, grender.TexelView] = {}

    def texels(i: int) -> grender.TexelView:
        if i not in seen:
            seen[i] = grender.instance_texel_view(mesh, size, views[i], dev)
        return seen[i]

    def access(i: int) -> gbatch.TexelAccess:
        return gbatch.TexelAccess(gbatch.texel_footprint(views[i], size), texels(i).similarity > 0)

    whole = cameras.width * cameras.height
    regions = _Lazy(lambda i: content_region(views[i].mask, whole) if crop else None)

    outputs = []
    todo = list(range(len(cameras)))
    while todo:
        limit = batch_limit(img2img_fn, (cameras.height, cameras.width), len(todo))
        group = todo[:1] if overlap is None else gbatch.independent_prefix(todo, _Lazy(access), overlap, limit)
        if len(group) > 1 and crop:  # one model call takes images of one size: the batch's largest part
            _, parts = batch_regions([regions[i] for i in group], whole + 1, cameras.width, cameras.height)
            for i, part in zip(group, parts):  # (every part fits under the whole view: none waits)
                regions[i] = None if part is None or part[2:] == (cameras.width, cameras.height) else part
        images = {i: grender.render_texture(views[i], texture, background) for i in group}
        requests = [PaintRequest(i, cameras[i], crop_region(images[i], regions[i]),
                                 crop_region(views[i].mask, regions[i]),
                                 crop_region(grender.depth_hint(views[i]), regions[i]), region=regions[i])
                    for i in group]
        for i, r, out in zip(group, requests, paint_views(img2img_fn, requests)):
            image = images[i]
            if out.shape != r.image.shape:
                raise RefineError(f"the img2img model returned {tuple(out.shape)}, expected {tuple(r.image.shape)}")
            out = paste_region(image, out.to(dev), regions[i])
            if histogram_matching:
                m = views[i].mask[None].float()
                out = gcolor.match_histograms(out[None].float(), image[None], m, m, space)[0]
            tv = texels(i)
            texture = similarity_update(texture, grender.inverse_render(out.float(), tv), tv.similarity)
            outputs.append(out.to(home))
            if on_iteration is not None:
                on_iteration(i, outputs[-1])
        todo = todo[len(group):]
    return texture.to(home), outputs
