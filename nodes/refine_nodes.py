"""GTexRefInpaint, GTexImg2ImgRefine, GTexHistogramMatch (paper Sec. 3.4)."""

from __future__ import annotations

import torch

from ..gtex_core.refine import color as gcolor
from ..gtex_core.refine import edit as gedit
from ..gtex_core.refine import epochs as grefine
from ..gtex_core.refine import stages as gstages
from ..gtex_core.render import cameras as gcam
from ..gtex_core.support import memory_estimate as gmem
from ..gtex_core.support import model_work as gwork
from . import _conditioning, _diffusion, _host, _inputs, _model_checks, _patch_control, _schedules, _style_patches
from ._checks import check_memory, finite_numbers, require_uvs, single_texture
from ._choices import Choices
from ._style_patches import bounded_attention_vae

_MODEL_INPUTS = {
    "model": _inputs.described(_inputs.MODEL, "SD1.x / SD2.x / SDXL model (style-consistent or plain)."),
    "positive": _inputs.POSITIVE,
    "negative": _inputs.NEGATIVE,
    "vae": _inputs.VAE,
    "mesh": _inputs.MESH,
    "texture": _inputs.TEXTURE,
}
_SAMPLING_INPUTS = {
    "seed": _inputs.described(_inputs.SEED, "Seed (per view: seed + view)."),
    "steps": _inputs.STEPS,
    "cfg": _inputs.CFG,
    "control_strength": _inputs.CONTROL_STRENGTH,
    "control_uncond": _inputs.CONTROL_UNCOND,
}
_CONTROL = {"control_net": _inputs.CONTROL_NET}
#: canvas value = the core's layout (gtex_core.refine.CANVAS_LAYOUTS)
CANVASES = Choices(
    values=("paper", "compact", "region"),
    legacy={"paper (reference | view)": "paper", "compact (the view's area)": "compact"},
    help={"paper": "the paper's [reference | view] at the view size (twice the area SD was trained on)",
          "compact": "the same scaled to the view's own area (nearer the model's native size; paints at 0.7x the "
                     "view resolution)",
          "region": "only the part of the view around its blank area (at least half the view each way), at the "
                    "view's resolution, beside the reference at that size; the compact canvas where that part "
                    "is not smaller"},
)
# last in the widget list, so workflows saved before it keep their values
_ETA = {"eta": ("FLOAT", {"default": 1.0, "min": 0.0, "max": 1.0, "step": 0.01,
                          "tooltip": "DDIM eta of the refinement sampler: 1 = the paper's sigma_i (fresh noise "
                                     "each step, the host's euler_ancestral), 0 = deterministic DDIM."})}


_EDIT_MASK = ("MASK", {"tooltip": "Local edit: texels (1, T, T) that may change (1); the rest of the texture is "
                                   "kept exactly (the sampler's edit_mask)."})


def _edit_mask(edit_mask, size: int):
    return None if edit_mask is None else gedit.as_texel_mask(edit_mask, size)


def host_painter(model, vae, prompts, *, seed, steps, cfg, denoise, control_net, control_strength, control_uncond,
                 eta, node, total, masked, work=None):
    """The host's side of a refinement epoch: ``paint(request) -> image`` diffuses one :class:`PaintRequest` with
    the user's model (the view's own prompt, its depth hint; the request's mask as the noise mask when
    ``masked``), checks for interruption and advances the node's progress bar; ``paint.paint_batch(requests)``
    diffuses several in as few model calls as :func:`_diffusion.fitting_batch` allows (each view with its own
    prompt: ``prompts(indices)`` gives a batch's conditioning, one row per view; views whose prompts differ in
    token length do not share a call, since the joint attention of FLUX, SD3 and Qwen-Image would see the
    repeated text). A style-consistent MODEL or VAE paints one view per call: the views of a call would share
    its attention and statistics.
    Seeds follow the call order (an inpainting epoch paints views by blank area, not by index), so a view gets
    the same seed and noise painted alone or in a batch. ``work`` (:class:`ModelWork`) counts the model calls the
    host makes."""
    bar = _host.progress_bar(total)
    count = {"n": 0}
    alone = _style_patches.is_cross_view_model(model) or _model_checks.is_cross_view_vae(vae)

    def limit(image_shape, n: int) -> int:
        return 1 if alone else _diffusion.fitting_batch(model, vae, n, image_shape, cfg)

    def token_lengths(index: int) -> tuple:
        pos, neg = prompts([index])
        return tuple(int(c.shape[1]) for side in (pos, neg) for c, _ in side)
    # Qwen-Image's model-patch control: wrapped once (a clone copies the patch), given each call's hints
    model = _patch_control.with_view_control_images(model, vae)
    if work is not None:
        model = _diffusion.counting_work(model, work)
    settings = dict(steps=steps, cfg=cfg, denoise=denoise, control_net=control_net,
                    control_strength=control_strength, control_uncond=bool(control_uncond), eta=eta, node=node)

    def run(requests: list) -> list:
        _host.check_interrupted()
        pos, neg = prompts([r.index for r in requests])  # one row per view: its own prompt
        seeds = [view_seed(seed, count["n"] + k) for k in range(len(requests))]
        # an inpainting canvas's reference half is kept by its mask: only the view half is decoded
        out = _diffusion.diffuse_images(model, pos, neg, vae, torch.stack([r.image for r in requests]), seeds=seeds,
                                     hints=torch.stack([r.hint for r in requests]),
                                     masks=torch.stack([r.mask for r in requests]) if masked else None,
                                     keep_left=requests[0].image.shape[1] // 2 if masked else 0, **settings)
        count["n"] += len(requests)
        bar.update_absolute(count["n"], total)
        return list(out)

    def paint(request: grefine.PaintRequest) -> torch.Tensor:
        return run([request])[0]

    def paint_batch(requests: list) -> list:
        fits = limit(requests[0].image.shape[:2], len(requests))
        results, chunk = [], []
        for r in requests:  # in order, at most ``fits`` a call, prompts of one token length
            if chunk and (len(chunk) >= fits or token_lengths(r.index) != token_lengths(chunk[0].index)):
                results += run(chunk)
                chunk = []
            chunk.append(r)
        return results + (run(chunk) if chunk else [])

    paint.paint_batch = paint_batch
    paint.batch_limit = limit
    return paint


def _edit(edit_mask, texture: torch.Tensor) -> gstages.Edit | None:
    mask = _edit_mask(edit_mask, texture.shape[0])
    return None if mask is None else gstages.Edit(texture, mask)


def view_seed(seed: int, view: int) -> int:
    """The seed of the ``view``-th painted view: ``seed + view``, wrapped to the 64-bit range the seed widget and
    ``torch.manual_seed`` take (a seed near 2^64 would otherwise overflow on the second view)."""
    return (int(seed) + int(view)) % 2**64


def _check_model_inputs(model, vae, control_net, node):
    _model_checks.diffusion_model_of(model, node)
    _model_checks.check_vae(model, vae, node)
    if control_net is not None:
        _model_checks.check_control_net(model, control_net, node)


def _check_schedule(model, node, steps, strength, eta):
    """Before any work: the model's schedule is one the refinement can sample, and steps/strength/eta fit it."""
    if not 0.0 <= eta <= 1.0:  # also refuses NaN
        raise grefine.RefineError(f"{node}: eta must lie in [0, 1], got {eta}")
    _schedules.noise_schedule(model, node).linear_time(int(steps), float(strength))


def _prompts_per_view(positive, negative, cameras, node):
    """Before any work: both conditionings fit the camera set; returns ``views(indices) -> (positive, negative)``
    for a batch of cameras, one row each (its own prompt with GTexViewPrompts or one prompt per camera, else the
    shared one)."""
    _conditioning.for_views(positive, cameras, node, "positive")
    _conditioning.for_views(negative, cameras, node, "negative")

    def views(indices):
        return (_conditioning.for_batch(positive, cameras, indices, node, "positive"),
                _conditioning.for_batch(negative, cameras, indices, node, "negative"))

    return views


def _check_epoch_memory(node, model, cameras, texture_size, bytes_of, what) -> None:
    """A refinement epoch's geometry (views and texel projections on the model's device) must fit that device."""
    from ..gtex_core import render as grender

    side = max(cameras.width, cameras.height)
    n = len(cameras)

    def need(view_size=side, texture_size=int(texture_size)):
        return bytes_of(n, view_size, texture_size)

    check_memory(node, f"{what} over {n} views of {cameras.width}x{cameras.height} on a {int(texture_size)}² texture",
                 need, (gmem.Setting("view_size", side, 64, label="the cameras' view size"),
                        gmem.Setting("texture_size", int(texture_size), 64, 64, label="the texture size")),
                 grender.geometry_device(_model_checks.load_device(model)))


#: Reference Inpaint's min_blank (%): measured with benchmarks/bench_model_work.py (no oracle measure worse)
DEFAULT_MIN_BLANK = 1.0
#: The refiners' batch_overlap: measured with benchmarks/bench_model_work.py --overlaps (render PSNR within
#: 0.03 dB of the exact batches on three meshes at 128² and 256² views, fewer model calls)
DEFAULT_BATCH_OVERLAP = 0.1
# optional, so API prompts saved before them still validate (they get the defaults)
_BATCHING = {
    "batch_views": ("BOOLEAN", {"default": True,
                                "tooltip": "Paint views that do not interact (what one writes, the other neither "
                                           "reads nor writes) in one model call, as many as the device's free "
                                           "memory allows (on a CPU, while their latents are small)."}),
    "batch_overlap": ("FLOAT", {"default": DEFAULT_BATCH_OVERLAP, "min": 0.0, "max": 1.0, "step": 0.01,
                                "tooltip": "Let a view join a batch when the texels it shares with the batch are "
                                           "at most this share of what it writes (0: nothing shared, the same "
                                           "texture as painting the views in turn; more: bigger batches, "
                                           "approximately)."}),
}


def _overlap(batch_views: bool, batch_overlap: float, node: str) -> float | None:
    if not 0.0 <= batch_overlap <= 1.0:  # also refuses NaN
        raise grefine.RefineError(f"{node}: batch_overlap is a share in [0, 1], got {batch_overlap}")
    return float(batch_overlap) if batch_views else None


def inpaint_info(outcome: grefine.InpaintOutcome, n_views: int, min_blank: float, work: gwork.ModelWork) -> str:
    """The inpainting node's info: what it painted, what it skipped and what the model did."""
    batches = sum(1 for k, it in enumerate(outcome.iterations) if k == 0 or it.batch_start)
    lines = [f"inpainted {len(outcome.iterations)} of {n_views} views in {batches} batches"]
    if outcome.skipped:
        lines.append(f"skipped {len(outcome.skipped)} views with a blank area under {min_blank:g} % of the view "
                     f"(views {', '.join(str(s.view) for s in outcome.skipped)}); {outcome.texels_left} texels "
                     "left to the surface fill")
    lines.append(work.describe())
    return "\n".join(lines)


class GTexRefInpaint:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                **_MODEL_INPUTS,
                "coverage": ("MASK", {"tooltip": "Painted texels (1, T, T) of the texture (e.g. the sampler's)."}),
                "cameras": ("GTEX_CAMERAS", {"tooltip": "Inpainting views (paper: 13)."}),
                **_SAMPLING_INPUTS,
                "denoise": ("FLOAT", {"default": 1.0, "min": 0.01, "max": 1.0, "step": 0.01,
                                      "tooltip": "The fraction of the noise schedule the blank areas are "
                                                 "re-noised to (1: from pure noise)."}),
                "blur_radius": ("INT", {"default": 8, "min": 0, "max": 128,
                                        "tooltip": "Gaussian blur of the blank mask in pixels (soft transitions)."}),
                "reference_index": ("INT", {"default": 0, "min": 0, "max": 63,
                                            "tooltip": "Reference view C_0: index into reference_cameras (default: "
                                                       "the paper's sampling set; 0 = front)."}),
                **_ETA,
                "match_colours": ("BOOLEAN", {"default": True,
                                              "tooltip": "Shift each new patch's colour to the painted ring "
                                                         "around it (the model's and the VAE's colour drift) "
                                                         "before it is written."}),
                "canvas": CANVASES.input("region", "What the model paints."),
            },
            "optional": {
                # optional, so API prompts saved before it still validate (they get the default)
                "min_blank": ("FLOAT", {"default": DEFAULT_MIN_BLANK, "min": 0.0, "max": 99.0, "step": 0.1,
                                        "tooltip": "Skip views whose blank area is smaller than this share (%) of "
                                                   "the view's foreground: a whole diffusion for a few texels. "
                                                   "What they would paint takes the colour of the painted surface "
                                                   "around it (the info output counts the texels). 0 paints every "
                                                   "view with a blank pixel (the paper)."}),
                **_BATCHING,
                **_CONTROL,
                "reference_cameras": ("GTEX_CAMERAS", {"tooltip": "Camera set the reference view is taken from "
                                                                  "(connect the sampling cameras)."}),
                "edit_mask": _EDIT_MASK,
            },
        }

    RETURN_TYPES = ("IMAGE", "MASK", "IMAGE", "STRING", "STRING")
    RETURN_NAMES = ("texture", "coverage", "inpainted_views", "mode", "info")
    OUTPUT_TOOLTIPS = ("Texture with the blank areas filled.", "Grown coverage.",
                       "Per iteration: reference | inpainted view.", "Which inpainting path was used.",
                       "Views painted and skipped, texels left to the surface fill, and the model's work.")
    FUNCTION = "inpaint"
    CATEGORY = "GenesisTex/refine"
    DESCRIPTION = "Reference-based inpainting epoch: fills what the sampling views never saw (paper Sec. 3.4.1)."

    @classmethod
    def VALIDATE_INPUTS(cls, canvas=None):
        return CANVASES.validate(canvas, "canvas")  # labels of earlier versions load too

    def inpaint(self, model, positive, negative, vae, mesh, texture, coverage, cameras, seed, steps, cfg,
                control_strength, control_uncond, denoise, blur_radius, reference_index, eta=1.0,
                match_colours=True, canvas="region", min_blank=DEFAULT_MIN_BLANK, batch_views=True,
                batch_overlap=DEFAULT_BATCH_OVERLAP, control_net=None, reference_cameras=None, edit_mask=None):
        finite_numbers("GTexRefInpaint", cfg=cfg, control_strength=control_strength, denoise=denoise, eta=eta,
                       min_blank=min_blank, batch_overlap=batch_overlap)
        overlap = _overlap(batch_views, batch_overlap, "GTexRefInpaint")
        if not 0.0 <= min_blank < 100.0:
            raise grefine.RefineError(f"GTexRefInpaint: min_blank is a percentage of the view in [0, 100), got "
                                      f"{min_blank}")
        canvas = CANVASES.resolve(canvas, "GTexRefInpaint", "canvas")
        _check_model_inputs(model, vae, control_net, "GTexRefInpaint")
        _check_schedule(model, "GTexRefInpaint", steps, denoise, eta)
        vae = bounded_attention_vae(vae)
        require_uvs(mesh, "GTexRefInpaint", "inpainting a texture")
        tex = single_texture(texture)
        if coverage.ndim != 3 or coverage.shape[0] != 1:
            raise grefine.RefineError(f"coverage must be a MASK of shape (1, T, T), got {tuple(coverage.shape)}")
        grefine.check_texture(tex, coverage[0])
        edit = _edit(edit_mask, tex)
        if len(cameras) == 0:
            raise grefine.RefineError("the inpainting camera set is empty")
        if reference_cameras is None:
            reference_cameras = cameras.with_views(gcam.PAPER_SAMPLING, name="sampling")
        if not 0 <= reference_index < len(reference_cameras):
            raise grefine.RefineError(f"reference_index {reference_index} is outside the reference camera set "
                                      f"(0..{len(reference_cameras) - 1})")
        ref = reference_cameras.subset([reference_index]).resized(cameras.width, cameras.height)[0]
        prompts = _prompts_per_view(positive, negative, cameras, "GTexRefInpaint")
        _check_epoch_memory("GTexRefInpaint", model, cameras, tex.shape[0], gmem.inpaint_bytes, "inpainting")
        mode = ("inpainting checkpoint (9-channel UNet): host inpaint conditioning + noise mask"
                if _model_checks.is_inpaint_model(model) else
                f"noise-mask inpainting (latent blending) with {_model_checks.model_kind(model)}")
        work = gwork.ModelWork()
        paint = host_painter(model, vae, prompts, seed=seed, steps=steps, cfg=cfg, denoise=denoise,
                             control_net=control_net, control_strength=control_strength,
                             control_uncond=control_uncond, eta=eta, node="GTexRefInpaint", total=len(cameras),
                             masked=True, work=work)
        result = gstages.inpaint(mesh, cameras, tex, coverage[0].bool(), ref, paint, edit=edit,
                                 blur_radius=int(blur_radius), device=_model_checks.load_device(model),
                                 match_colours=bool(match_colours), layout=canvas, min_blank=float(min_blank) / 100,
                                 overlap=overlap)
        its = result.iterations
        if canvas == "region":  # canvases of several sizes: each shown as reference | the whole view painted
            w, h = cameras.width, cameras.height
            views = torch.stack([torch.cat([grefine.resize_image(it.result[:, :it.result.shape[1] // 2], w, h),
                                            it.painted_view.to(it.result.dtype)], dim=1) for it in its]) if its \
                else torch.zeros((1, h, 2 * w, 3))
        else:
            cw, ch = grefine.canvas_half_size(cameras.width, cameras.height, canvas)
            views = torch.stack([it.result for it in its]) if its else torch.zeros((1, ch, 2 * cw, 3))
        return (result.texture[None].clamp(0, 1), result.coverage[None].float(), views.clamp(0, 1), mode,
                inpaint_info(result, len(cameras), float(min_blank), work))


class GTexImg2ImgRefine:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                **_MODEL_INPUTS,
                "cameras": ("GTEX_CAMERAS", {"tooltip": "Img2img views (paper: 8 at elevation 0)."}),
                "strength": ("FLOAT", {"default": 0.35, "min": 0.01, "max": 1.0, "step": 0.01,
                                       "tooltip": "The fraction of the noise schedule each rendering is re-noised "
                                                  "to and denoised from (0.35 on SD: timestep 349 of 1000; 1 "
                                                  "redraws it); 0.35 keeps the sampled layout and colours and "
                                                  "redraws seams and blur. All `steps` run inside it."}),
                **_SAMPLING_INPUTS,
                "histogram_matching": ("BOOLEAN", {"default": True, "tooltip": "Match the decoded foreground's "
                                                                               "colours to the rendering's."}),
                "match_space": (list(gcolor.SPACES), {"tooltip": "Colour space of the histogram matching."}),
                **_ETA,
            },
            "optional": {**_CONTROL, "edit_mask": _EDIT_MASK, **_BATCHING,
                         # last and optional, so workflows and API prompts saved before it keep their values
                         "crop_views": ("BOOLEAN", {"default": True,
                                                    "tooltip": "Repaint only the part of each view around the "
                                                               "object (at least half the view each way), at the "
                                                               "view's resolution: the model's work on the "
                                                               "background is left out. Off: whole views."})},
        }

    RETURN_TYPES = ("IMAGE", "IMAGE", "STRING")
    RETURN_NAMES = ("texture", "refined_views", "info")
    OUTPUT_TOOLTIPS = ("Refined texture.", "The refined view images, in camera order.", "The model's work.")
    FUNCTION = "refine"
    CATEGORY = "GenesisTex/refine"
    DESCRIPTION = "Img2img epoch with histogram matching and similarity-weighted update (paper Sec. 3.4.2)."

    def refine(self, model, positive, negative, vae, mesh, texture, cameras, strength, seed, steps, cfg,
               control_strength, control_uncond, histogram_matching, match_space, eta=1.0, control_net=None,
               edit_mask=None, batch_views=True, batch_overlap=DEFAULT_BATCH_OVERLAP, crop_views=True):
        finite_numbers("GTexImg2ImgRefine", cfg=cfg, control_strength=control_strength, strength=strength, eta=eta,
                       batch_overlap=batch_overlap)
        overlap = _overlap(batch_views, batch_overlap, "GTexImg2ImgRefine")
        _check_model_inputs(model, vae, control_net, "GTexImg2ImgRefine")
        _check_schedule(model, "GTexImg2ImgRefine", steps, strength, eta)
        vae = bounded_attention_vae(vae)
        if not 0.0 < strength <= 1.0:
            raise grefine.RefineError(f"strength must lie in (0, 1], got {strength}")
        require_uvs(mesh, "GTexImg2ImgRefine", "refining a texture")
        tex = single_texture(texture)
        grefine.check_texture(tex)
        edit = _edit(edit_mask, tex)
        if len(cameras) == 0:
            raise grefine.RefineError("the img2img camera set is empty")
        prompts = _prompts_per_view(positive, negative, cameras, "GTexImg2ImgRefine")
        _check_epoch_memory("GTexImg2ImgRefine", model, cameras, tex.shape[0],
                            lambda n, view_size, texture_size: gmem.img2img_bytes(view_size, texture_size), "img2img")
        work = gwork.ModelWork()
        paint = host_painter(model, vae, prompts, seed=seed, steps=steps, cfg=cfg, denoise=strength,
                             control_net=control_net, control_strength=control_strength,
                             control_uncond=control_uncond, eta=eta, node="GTexImg2ImgRefine", total=len(cameras),
                             masked=False, work=work)
        out, views = gstages.img2img(mesh, cameras, tex, paint, edit=edit,
                                     histogram_matching=bool(histogram_matching), space=match_space,
                                     device=_model_checks.load_device(model), overlap=overlap, crop=bool(crop_views))
        info = f"refined {len(views)} views\n{work.describe()}"
        return (out[None].clamp(0, 1), torch.stack(views).clamp(0, 1), info)


class GTexHistogramMatch:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "source": ("IMAGE", {"tooltip": "Images to recolour (batch)."}),
                "reference": ("IMAGE", {"tooltip": "Target colours: one image, or one per source image."}),
                "space": (list(gcolor.SPACES), {"tooltip": "Match per channel in RGB or CIE Lab."}),
            },
            "optional": {
                "source_mask": ("MASK", {"tooltip": "Only these source pixels change and count."}),
                "reference_mask": ("MASK", {"tooltip": "Only these reference pixels count."}),
            },
        }

    RETURN_TYPES = ("IMAGE",)
    FUNCTION = "match"
    CATEGORY = "GenesisTex/refine"
    DESCRIPTION = "Exact per-channel histogram matching with optional masks."

    def match(self, source, reference, space, source_mask=None, reference_mask=None):
        return (gcolor.match_histograms(source, reference, source_mask, reference_mask, space).clamp(0, 1),)
