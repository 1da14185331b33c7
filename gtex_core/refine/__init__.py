"""The refinement stages: inpainting and img2img epochs, canvases, view batches, colour, edits, stages.

The refinement stages (Sec. 3.4) and what every stage shares at its end: the inpainting and img2img epochs over a
paint callback (``epochs``), their canvases (``canvas``), which views share a model call (``view_batches``),
histogram matching (``color``), local edits (``edit``) and each stage around its model, as the nodes and the oracle
both run it (``stages``).
"""

from . import canvas, color, edit, epochs, stages, view_batches
from .epochs import (
    CANVAS_LAYOUTS,
    REGION_MIN_SHARE,
    REGION_STEP,
    InpaintIteration,
    InpaintOutcome,
    PaintRequest,
    RefineError,
    SkippedView,
    batch_limit,
    batch_regions,
    blank_pixels,
    blur_mask,
    canvas_half_size,
    check_texture,
    common_size,
    content_region,
    crop_region,
    fit_image,
    grow_region,
    img2img_epoch,
    inpaint_epoch,
    match_patch_colour,
    paint_region,
    paint_views,
    paste_region,
    resize_image,
    shared_regions,
    side_by_side,
    similarity_update,
)

__all__ = [
    "CANVAS_LAYOUTS", "InpaintIteration", "InpaintOutcome", "PaintRequest", "REGION_MIN_SHARE", "REGION_STEP",
    "RefineError", "SkippedView", "batch_limit", "batch_regions", "blank_pixels", "blur_mask", "canvas",
    "canvas_half_size", "check_texture", "color", "common_size", "content_region", "crop_region", "edit",
    "epochs", "fit_image", "grow_region", "img2img_epoch", "inpaint_epoch", "match_patch_colour",
    "paint_region", "paint_views", "paste_region", "resize_image", "shared_regions", "side_by_side",
    "similarity_update", "stages", "view_batches",
]
