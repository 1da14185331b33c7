"""The whole GenesisTex pipeline on analytic "oracle" models, and the weight-free measures of its result.

The oracle models know the ground-truth texture (a textured mesh's own texture, or a smooth colour field for
meshes without one) and reproduce the failure modes the method exists to fix, so the measures show what each part
buys without any network weights:

* Sampling (Algorithm 1): an "identity VAE" (latents are RGB at 1/8 of the view) and a denoiser whose x0 is the
  view's ground-truth rendering passed through a style layer (:func:`style_layer`: group norm, a per-view style
  drift, self-attention), under a Gaussian prior of width tau (the posterior mean, so x0 depends on the noisy
  input as a network's does). With style consistency the layer's group-norm statistics and attention keys span
  all views (the same :mod:`gtex_core.diffusion.consistency` math the patched UNet uses); without, each view's own.
* Reference-based inpainting: returns the ground-truth rendering of the view under the blank mask.
* Img2img: moves the rendering ``strength`` of the way to the ground truth, with a colour drift (the VAE's) that
  histogram matching removes.

:func:`run_pipeline` runs the stages a :class:`PipelineConfig` switches on, :func:`measure` gives a result's
:class:`Measures` (coverage, view disagreement, PSNR/SSIM against the ground truth, seams). Everything is
deterministic per seed; :mod:`gtex_core.evaluation.ablation` builds the paper's ablation tables from it.
"""


from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from .. import render as grender
from .. import uv as guv
from ..diffusion import align as galign
from ..diffusion import consistency as gcons
from ..diffusion import sampling as gs
from ..errors import GTexError
from ..geometry import GTexMesh
from ..refine import edit as gedit
from ..refine import epochs as grefine
from ..refine import stages as gstages
from ..render import cameras as gcam
from ..support import model_work as gwork
from .coverage import coverage_report, texel_face_ids
from .metrics import psnr, ssim
from .reprojection import reprojection_consistency
from .seams import seam_report

# The paper's protocol renders front, back, top and both sides (Sec. 4.3); (elevation, azimuth).
CANONICAL_VIEWS = ((0, 0), (0, 180), (90, 0), (0, 90), (0, 270))
CANONICAL_NAMES = ("front", "back", "top", "right", "left")


class EvaluationError(GTexError):
    """Invalid evaluation settings; the message names the setting."""


def sd15_sigma(t):
    """Stable Diffusion 1.x's scaled-linear schedule, sigma(t) log-interpolated in t (ModelSamplingDiscrete)."""
    betas = torch.linspace(0.00085 ** 0.5, 0.012 ** 0.5, 1000, dtype=torch.float64) ** 2
    ac = torch.cumprod(1 - betas, 0)
    sig = ((1 - ac) / ac).sqrt()
    t = torch.as_tensor(t, dtype=torch.float64)
    lo = t.floor().long().clamp(0, 999)
    hi = (lo + 1).clamp(max=999)
    w = t - lo
    return (sig[lo].log() * (1 - w) + sig[hi].log() * w).exp()


@dataclass(frozen=True)
class PipelineConfig:
    """One pipeline variant. Defaults follow the paper's settings at reduced resolution (CPU-sized)."""

    style_consistency: bool = True
    dynamic_alignment: bool = True
    inpainting: bool = True
    img2img: bool = True
    view_size: int = 512
    texture_size: int = 512
    steps: int = 20
    seed: int = 0
    sampling_views: tuple = gcam.PAPER_SAMPLING
    # oracle behaviour
    view_drift: float = 0.15  # per-view colour offset amplitude (style drift)
    attention_mix: float = 0.5  # share of the style layer's attention output
    attention_temperature: float = 0.05
    prior_tau: float = 0.2
    img2img_strength: float = 0.5
    img2img_drift: tuple[float, float] = (0.9, 0.05)  # gain, offset of the VAE colour drift
    merge_temperature: float = grender.BAKE_TEMPERATURE  # the RGB bake (the sampler node's merge_temperature)
    align_temperature: float = grender.ALIGN_TEMPERATURE  # z_unitex of the latent alignment
    merge_falloff: bool = True  # weights fall to 0 as a view sees a texel edge-on (render.similarity_softmax)
    fill_unpainted: bool = True  # unpainted texels take nearby painted colour after sampling and inpainting
    inpaint_blend: bool = True  # painted texels under the blurred mask's falloff blend into a new patch
    inpaint_match_colours: bool = True  # a new patch's colour is shifted to its painted ring first
    inpaint_layout: str = "paper"  # the inpainting canvas (refine.CANVAS_LAYOUTS)
    inpaint_min_blank: float = 0.0  # views with a smaller blank share of their foreground are not inpainted
    batch_overlap: float | None = None  # refiners: None one view per model call, else refine's batching overlap
    img2img_crop: bool = False  # img2img repaints the part of each view around the object (refine.content_region)
    # what the model work is counted with (model_work): the nodes' settings (the oracles need no steps or CFG)
    cfg: float = 7.5
    inpaint_steps: int = 20
    img2img_steps: int = 20

    def validate(self) -> None:
        for name in ("view_size", "texture_size"):
            v = getattr(self, name)
            if v <= 0 or v % 8:
                raise EvaluationError(f"{name} must be a positive multiple of 8, got {v}")
        if self.steps < 1:
            raise EvaluationError(f"steps must be >= 1, got {self.steps}")
        if self.inpaint_layout not in grefine.CANVAS_LAYOUTS:
            raise EvaluationError(f"inpaint_layout must be one of {list(grefine.CANVAS_LAYOUTS)}, "
                                  f"got {self.inpaint_layout!r}")


@dataclass
class StageRecord:
    name: str
    texture: torch.Tensor  # (T, T, 3)
    coverage: torch.Tensor  # (T, T) bool
    seconds: float
    work: gwork.ModelWork = field(default_factory=gwork.ModelWork)  # what a model would be asked for


@dataclass
class PipelineResult:
    config: PipelineConfig
    stages: list[StageRecord]
    sampled_views: torch.Tensor  # (N, H, W, 3) decoded sampling views before the merge
    sampling_cameras: gcam.CameraSet
    ground_truth_views: torch.Tensor  # (N, H, W, 3) the ground truth rendered from the sampling cameras
    sampling_masks: torch.Tensor  # (N, H, W) bool foreground of the sampling views

    @property
    def texture(self) -> torch.Tensor:
        return self.stages[-1].texture

    @property
    def coverage(self) -> torch.Tensor:
        return self.stages[-1].coverage


def evaluation_mesh(mesh: GTexMesh, options: guv.UnwrapOptions | None = None) -> GTexMesh:
    """The mesh as the oracles use it. A textured mesh keeps its own UVs, even mirrored or overlapping ones: its
    texture is the ground truth only in its own layout. Any other mesh gets valid UVs (kept if valid, else
    xatlas with ``options``: give the UV Unwrap node's, e.g. its texture size, to count the work the nodes do on
    the same layout) and no texture, so :func:`ground_truth_texture` gives it the smooth colour field."""
    if mesh.uvs is not None and mesh.texture is not None:
        return mesh
    return guv.ensure_uvs(mesh.replace(texture=None), "keep", options or guv.UnwrapOptions())[0]


def ground_truth_texture(mesh: GTexMesh, size: int) -> torch.Tensor:
    """(T, T, 3) ground truth for the oracles: the mesh's own texture resampled to T, else a smooth colour field
    of the surface position (gutters filled), so untextured meshes can be evaluated too."""
    mesh.require_uvs("the ground-truth texture of an evaluation")
    if mesh.texture is not None:
        tex = mesh.texture.float()
        if tex.shape[0] != size or tex.shape[1] != size:
            tex = F.interpolate(tex.permute(2, 0, 1)[None], size=(size, size), mode="area")[0].permute(1, 2, 0)
        return tex.clamp(0, 1)
    tg = grender.texel_geometry(mesh, size)
    p = tg.position.float()
    field_ = torch.stack([0.5 + 0.4 * torch.sin(2.5 * p[..., 0] + 1.0),
                          0.5 + 0.4 * torch.sin(2.0 * p[..., 1] + 2.0 * p[..., 2]),
                          0.5 + 0.4 * torch.cos(3.0 * p[..., 2] - p[..., 0])], dim=-1)
    return guv.fill_gutters(field_, tg.mask)


def _view_drifts(n: int, amplitude: float, seed: int) -> torch.Tensor:
    """(N, 3, 1, 1) per-view colour offsets in [-amplitude, amplitude]; view 0 has none."""
    gen = torch.Generator().manual_seed(1000 + seed)
    d = amplitude * (torch.rand((n, 3), generator=gen) * 2 - 1)
    d[0] = 0.0
    return d[:, :, None, None]


def style_layer(h: torch.Tensor, num_views: int, joint: bool, drift: torch.Tensor, attention_mix: float,
                temperature: float, gamma: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """The oracle denoiser's style layer on (N, 3, h, w) maps, in the order a UNet block applies them:

    1. group norm (one group per channel) with the fixed affine ``gamma``, ``beta`` (3,); statistics over all
       views when ``joint`` (they then equal the affine, so colours pass unchanged), else over each view alone
       (each view is re-normalised by its own content: the same surface point gets another colour per view);
    2. the view's own style drift ``drift`` (N, 3, 1, 1), added;
    3. self-attention over colour tokens, keys from all views when ``joint`` (the drifts are averaged towards
       the views' mean), else from the view itself; ``attention_mix`` of its output is mixed in.
    """
    n, c, hh, ww = h.shape
    if joint:
        x = gcons.cross_view_group_norm(h, num_views, c, gamma, beta)
    else:
        x = F.group_norm(h, c, gamma, beta)
    x = x + drift
    tokens = x.flatten(2).transpose(1, 2)  # (N, L, C)
    keys = gcons.gather_views(tokens, num_views, gcons.scope_indices(num_views, "all")) if joint else tokens
    attn = F.scaled_dot_product_attention(tokens[:, None], keys[:, None], keys[:, None],
                                          scale=1.0 / temperature)[:, 0]
    mixed = (1 - attention_mix) * tokens + attention_mix * attn
    return mixed.transpose(1, 2).reshape(n, c, hh, ww)


def _upsample(latents: torch.Tensor, size: int) -> torch.Tensor:
    """Identity-VAE decode: (N, 3, h, w) -> (N, H, W, 3)."""
    return F.interpolate(latents, size=(size, size), mode="bilinear", align_corners=False).permute(0, 2, 3, 1)


def oracle_targets(mesh, views, size, gt, name):
    """Cameras and ground-truth renders (N, H, W, 3) of a refinement camera set; the oracles paint the view a
    request names (``PaintRequest.index``) from its ground-truth render."""
    cams = gcam.make_camera_set(views, size, size, name=name)
    geo = grender.render_geometry(mesh, cams)
    return cams, torch.stack([grender.render_texture(v, gt, 1.0) for v in geo])


def oracle_inpainter(targets: torch.Tensor):
    """The oracle inpainting model: a :class:`refine.PaintRequest` -> its canvas with the view half's masked area
    replaced by ``targets[index]`` (N, H, W, 3), the ground truth rendered from the epoch's cameras."""

    def paint(request: grefine.PaintRequest) -> torch.Tensor:
        out = request.image.clone()
        half = request.image.shape[1] // 2  # the canvas may be scaled (layout "compact") or a region
        m = request.mask[:, half:, None]
        target = grefine.resize_image(grefine.crop_region(targets[request.index], request.region), half,
                                      request.image.shape[0])
        out[:, half:] = request.image[:, half:] * (1 - m) + target * m
        return out

    return paint


def oracle_img2img(targets: torch.Tensor, strength: float, drift: tuple[float, float]):
    """The oracle img2img model: moves the rendering ``strength`` of the way to ``targets[index]`` (N, H, W, 3) on
    the foreground, with the VAE's colour drift ``(gain, offset)``."""
    gain, offset = drift

    def paint(request: grefine.PaintRequest) -> torch.Tensor:
        image = request.image
        out = (1 - strength) * image + strength * grefine.crop_region(targets[request.index], request.region)
        return torch.where(request.mask[..., None], (out * gain + offset).clamp(0, 1), image)

    return paint


class CountedPainter:
    """An oracle model behind the host painter's entry points (one request, or a batch): counts the model work
    the calls would cost with ``steps`` steps at ``cfg`` (:func:`model_work.diffusion_work`, a batch per call)."""

    def __init__(self, paint, steps: int, cfg: float):
        self.paint, self.steps, self.cfg = paint, int(steps), float(cfg)
        self.work = gwork.ModelWork()

    def _count(self, requests) -> None:
        h, w = requests[0].image.shape[:2]
        self.work += gwork.diffusion_work(len(requests), h, w, self.steps, self.cfg, batch=len(requests))

    def __call__(self, request: grefine.PaintRequest) -> torch.Tensor:
        self._count([request])
        return self.paint(request)

    def paint_batch(self, requests) -> list[torch.Tensor]:
        self._count(requests)
        return [self.paint(r) for r in requests]


@dataclass
class EditInputs:
    """A local re-texturing run: the existing texture (T, T, 3) and the (T, T) edit mask (1 = repaint).
    ``tie``: sampling ties the kept part of the views to the existing texture (False: the kept texels are only
    pasted back at the end, the comparison)."""

    texture: torch.Tensor
    mask: torch.Tensor
    tie: bool = True


def run_pipeline(mesh: GTexMesh, config: PipelineConfig = PipelineConfig(), gt_texture: torch.Tensor | None = None,
                 on_stage=None, edit: EditInputs | None = None) -> PipelineResult:
    """Sampling -> inpainting -> img2img + histogram matching with oracle models (the switches in ``config``).

    ``on_stage(name)`` is called as each stage starts (progress). ``edit``: repaint only the edit mask's region
    of an existing texture (what the nodes do with an ``edit_mask``)."""
    config.validate()
    size = config.view_size
    gt = gt_texture if gt_texture is not None else ground_truth_texture(mesh, config.texture_size)
    stages: list[StageRecord] = []

    # --- texture-space sampling (Algorithm 1) ------------------------------------------------------------------
    if on_stage:
        on_stage("sampling")
    t0 = time.perf_counter()
    cams = gcam.make_camera_set(config.sampling_views, size, size, name="sampling")
    full_views = grender.render_geometry(mesh, cams)
    gt_views = torch.stack([grender.render_texture(v, gt, 0.5) for v in full_views])
    gt_lat = F.avg_pool2d(gt_views.permute(0, 3, 1, 2), 8)
    n = len(cams)
    # The style layer's affine parameters are the joint statistics of the ground truth: with joint statistics
    # the group norm returns its input's colours, with per-view statistics each view is re-normalised.
    flat = gt_lat.transpose(0, 1).reshape(3, -1)
    gamma, beta = flat.std(1), flat.mean(1)
    styled = style_layer(gt_lat, n, config.style_consistency, _view_drifts(n, config.view_drift, config.seed),
                         config.attention_mix, config.attention_temperature, gamma, beta).clamp(0, 1)
    views = gs.build_latent_views(mesh, cams, 4 * (size // 8), config.align_temperature, full_views=full_views,
                                  falloff=config.merge_falloff)
    sigmas = gs.linear_time_sigmas(sd15_sigma, config.steps)
    n_views, channels, lat_h, lat_w = gt_lat.shape
    noise = gs.SamplerNoise.generate((n_views, channels, lat_h, lat_w), config.steps, config.seed)
    schedule = galign.AlignSchedule() if config.dynamic_alignment else galign.AlignSchedule("constant", high=0.0)
    tau2 = config.prior_tau ** 2

    def denoiser(x, sigma):
        return styled + tau2 / (tau2 + sigma ** 2) * (x - styled)

    known = None
    if edit is not None and edit.tie:  # the identity VAE: a latent is the view at 1/8
        lat = F.avg_pool2d(gedit.known_views(full_views, edit.texture).permute(0, 3, 1, 2), 8)
        known = gs.KnownContent(lat, gedit.view_keep_weights(full_views, edit.mask))
    x0 = gs.texture_space_sampling(denoiser, sigmas, views, noise, schedule.weights(config.steps), known=known)
    decoded = _upsample(x0, size).clamp(0, 1)
    kept = None if edit is None else gstages.Edit(edit.texture, edit.mask)
    texture, coverage = gstages.bake_sampled_views(mesh, cams, decoded, config.texture_size,
                                                   config.merge_temperature, views=full_views,
                                                   falloff=config.merge_falloff, edit=kept,
                                                   fill=config.fill_unpainted)
    stages.append(StageRecord("sampling", texture, coverage, time.perf_counter() - t0,
                              gwork.diffusion_work(n, size, size, config.steps, config.cfg, batch=n)))

    # --- reference-based inpainting -------------------------------------------------------------------------
    if config.inpainting:
        if on_stage:
            on_stage("inpainting")
        t0 = time.perf_counter()
        icams, igt = oracle_targets(mesh, gcam.PAPER_INPAINTING, size, gt, "inpainting")
        painter = CountedPainter(oracle_inpainter(igt), config.inpaint_steps, config.cfg)
        inpainted = gstages.inpaint(mesh, icams, texture, coverage, cams[0], painter, edit=kept,
                                    fill=config.fill_unpainted, match_colours=config.inpaint_match_colours,
                                    blend=config.inpaint_blend, layout=config.inpaint_layout,
                                    min_blank=config.inpaint_min_blank, overlap=config.batch_overlap)
        texture, coverage = inpainted.texture, inpainted.coverage
        stages.append(StageRecord("inpainting", texture, coverage, time.perf_counter() - t0, painter.work))

    # --- img2img + histogram matching -----------------------------------------------------------------------
    if config.img2img:
        if on_stage:
            on_stage("img2img")
        t0 = time.perf_counter()
        rcams, rgt = oracle_targets(mesh, gcam.PAPER_IMG2IMG, size, gt, "img2img")
        painter = CountedPainter(oracle_img2img(rgt, config.img2img_strength, config.img2img_drift),
                                 config.img2img_steps, config.cfg)
        texture, _ = gstages.img2img(mesh, rcams, texture, painter, edit=kept, overlap=config.batch_overlap,
                                     crop=config.img2img_crop)
        stages.append(StageRecord("img2img", texture, coverage, time.perf_counter() - t0, painter.work))
    return PipelineResult(config, stages, decoded, cams, gt_views, torch.stack([v.mask for v in full_views]))


# ----------------------------------------------------------------------------------------------------------------
# Measures of a result


@dataclass
class Measures:
    """Weight-free measures of one textured result against the ground truth.

    Attributes:
        coverage: painted share of the surface (area-weighted).
        view_disagreement: mean |colour difference| of the sampled views reprojected into each other (decoded
            views, before the merge).
        views_psnr: the sampled views vs the ground truth rendered from the same cameras (foreground).
        render_psnr, render_ssim: the textured mesh from the five canonical views vs the ground truth's renders
            (white background, foreground pixels).
        texture_psnr: texture vs ground truth on all chart texels (unpainted texels count).
        painted_psnr: the same on painted texels only.
        seam_ratio: :func:`gtex_core.evaluation.seams.seam_report`.
    """

    coverage: float
    view_disagreement: float
    views_psnr: float
    render_psnr: float
    render_ssim: float
    texture_psnr: float
    painted_psnr: float
    seam_ratio: float
    unseen: list = field(default_factory=list)
    stage_coverage: dict = field(default_factory=dict)  # stage name -> painted share of the surface after it
    seconds: float = 0.0


def canonical_cameras(size: int) -> gcam.CameraSet:
    """The paper's five evaluation views (:data:`CANONICAL_VIEWS`) at ``size`` x ``size`` pixels."""
    return gcam.make_camera_set(CANONICAL_VIEWS, size, size, name="canonical")


def measure(mesh: GTexMesh, result: PipelineResult, gt_texture: torch.Tensor, render_size: int = 256) -> Measures:
    """The :class:`Measures` of ``result`` against the (T, T, 3) ground-truth texture, the canonical views rendered
    at ``render_size``² pixels."""
    tex = result.texture.clamp(0, 1)
    stage_reports = {s.name: coverage_report(mesh, s.coverage) for s in result.stages}
    cov = stage_reports[result.stages[-1].name]
    cons = reprojection_consistency(mesh, result.sampling_cameras, result.sampled_views)
    ccams = canonical_cameras(render_size)
    ours = grender.render_view_maps(mesh, ccams, tex, background=1.0)
    ref = grender.render_view_maps(mesh, ccams, gt_texture, background=1.0)
    fg = ours.mask.bool()
    chart = texel_face_ids(mesh, tex.shape[0]) >= 0
    return Measures(
        coverage=cov.area_fraction,
        view_disagreement=cons.mean_abs,
        views_psnr=psnr(result.sampled_views, result.ground_truth_views, result.sampling_masks),
        render_psnr=psnr(ours.color, ref.color, fg),
        render_ssim=ssim(ours.color, ref.color, fg),
        texture_psnr=psnr(tex, gt_texture, chart),
        painted_psnr=psnr(tex, gt_texture, chart & result.coverage.bool()),
        seam_ratio=seam_report(mesh, tex).ratio,
        unseen=cov.unseen,
        stage_coverage={name: rep.area_fraction for name, rep in stage_reports.items()},
        seconds=sum(s.seconds for s in result.stages),
    )
