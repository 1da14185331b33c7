"""Texture-space sampling (paper Sec. 3.2, Algorithm 1) over any denoiser, in k-diffusion form.

ComfyUI samplers see ``x = z / sqrt(alpha)`` and ``sigma = sqrt((1 - alpha) / alpha)`` and a model returning the
denoised x0 (the host's k-diffusion convention for eps models). Algorithm 1's mapping (Eq. 2) in that form, with s
the DDIM noise of the previous step (paper: sigma_{i+1}) and alpha the current cumulative alpha:

    x_i = M (R(z_tex) + c eps_prev) + (1 - M) (x0_prev + c eps_prev) + d eps,
    c = sqrt((1 - alpha - s^2) / alpha),   d = s / sqrt(alpha)

i.e. one DDIM step whose x0 estimate is replaced, on the foreground, by the rendering of the latent texture. The
first step (paper: z_tex = 0, z_bg ~ N(0, I), eps_hat_{T+1} ~ N(0, I), sigma_{T+1} = 0) is
``x = M sigma eps_init + (1 - M) z_bg sqrt(1 + sigma^2)``. After the model call, ``eps = (x - x0) / sigma``,
the latent textures are ``R^-1(x0)`` and dynamic alignment blends them (Eq. 7-8). The latent textures are
noise-free estimates (the paper's note: R and R^-1 interpolate, which would distort noise).

Flow-matching models (the host's CONST sampling: FLUX, SD3, Qwen-Image) add noise as x = (1 - sigma) x0 + sigma
eps, sigma in [0, 1]. Both forms are x = a x0 + b eps (eps models: a = 1, b = sigma; flow: a = 1 - sigma,
b = sigma), each a scaling of the VP state z = x / sqrt(a^2 + b^2) with alpha = a^2 / (a^2 + b^2), so Algorithm 1
is the same DDIM step in either (:func:`noise_scales`):

    x_i = a_i (M R(z_tex) + (1 - M) x0_prev) + sqrt(b_i^2 - s^2) eps_prev + s eps,   eps_prev = (x - a x0) / b

with s the DDIM noise in x's scale (``ddim_sigma`` times sqrt(a_i^2 + b_i^2)); the first step is
``x = M (a fg0 + b eps_init) + (1 - M) z_bg sqrt(a^2 + b^2)``, pure noise at a flow model's sigma = 1.

tests/core/test_sampling.py checks this against a literal VP-form implementation of Algorithm 1, and the flow form
against the eps form on the same VP path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from .. import render as grender
from ..errors import GTexError
from ..geometry import GTexMesh
from ..render.cameras import CameraSet
from ..support import grid as ggrid
from . import align as galign


class SamplingError(GTexError):
    """Invalid sampling inputs; the message names the input and the fix."""


@dataclass
class LatentViews:
    """Per-view geometry at latent resolution, precomputed once per (mesh, cameras, sizes) and moved to the
    model's device; everything per step is a few batched ``grid_sample`` calls (no loops over texels).

    Attributes:
        mask: (N, 1, h, w) foreground M_n at latent resolution.
        render_grid: (N, h, w, 2) grid_sample coordinates of each latent pixel's UV in the latent texture.
        inverse_grid: (N, Tl, Tl, 2) grid_sample coordinates of each latent texel in each view.
        visible: (N, 1, Tl, Tl) bool, texels each view sees.
        weights: (N, 1, Tl, Tl) softmax(R^-1(N_n)) merge weights.
        covered: (1, 1, Tl, Tl) bool, texels seen by any view.
    """

    mask: torch.Tensor
    render_grid: torch.Tensor
    inverse_grid: torch.Tensor
    visible: torch.Tensor
    weights: torch.Tensor
    covered: torch.Tensor

    @property
    def num_views(self) -> int:
        return int(self.mask.shape[0])

    def to(self, device=None, dtype=None) -> LatentViews:
        out = {}
        for f in fields(self):
            t = getattr(self, f.name)
            out[f.name] = t.to(device) if t.dtype == torch.bool else t.to(device, dtype or t.dtype)
        return LatentViews(**out)

    def render(self, textures: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
        """R: (N, C, Tl, Tl) latent textures -> (N, C, h, w) views.

        Bilinear sampling is normalised by the sampled coverage, so chart borders are not darkened by unseen
        texels; pixels that reach no covered texel at all take ``fallback`` (the view's own previous x0).
        """
        cov = self.covered.to(textures.dtype).expand(textures.shape[0], 1, -1, -1)
        num = F.grid_sample(textures * cov, self.render_grid, mode="bilinear", padding_mode="border",
                            align_corners=False)
        den = F.grid_sample(cov, self.render_grid, mode="bilinear", padding_mode="border", align_corners=False)
        return torch.where(den > 1e-3, num / den.clamp_min(1e-3), fallback)

    def inverse(self, images: torch.Tensor) -> torch.Tensor:
        """R^-1: (N, C, h, w) -> (N, C, Tl, Tl), zero on texels the view does not see."""
        out = F.grid_sample(images, self.inverse_grid, mode="bilinear", padding_mode="border", align_corners=False)
        return out * self.visible

    def align(self, textures: torch.Tensor, c: float) -> torch.Tensor:
        return galign.dynamic_align(textures, self.visible, self.weights, float(c))


def build_latent_views(mesh: GTexMesh, cameras: CameraSet, latent_texture_size: int,
                       temperature: float = grender.ALIGN_TEMPERATURE, downscale: int = 8,
                       full_views: list | None = None, falloff: bool = True) -> LatentViews:
    """Rasterize the views at latent resolution (view size / ``downscale``) and the UV layout at
    ``latent_texture_size``; precompute grids, visibility and merge weights. ``full_views``: the
    full-resolution :class:`ViewGeometry` list when the caller has it already (else rendered here)."""
    if cameras.width % downscale or cameras.height % downscale:
        raise SamplingError(
            f"view size {cameras.width}x{cameras.height} must be a multiple of {downscale} (latents are 1/"
            f"{downscale} of the image); set the camera width/height to multiples of {downscale}."
        )
    mesh.require_uvs("texture-space sampling")
    h, w = cameras.height // downscale, cameras.width // downscale
    size = latent_texture_size
    masks: list[torch.Tensor] = []
    grids: list[torch.Tensor] = []
    inverse_grid: list[torch.Tensor] = []
    visible_views: list[torch.Tensor] = []
    similarity: list[torch.Tensor] = []
    if full_views is None:
        full_views = grender.render_geometry(mesh, cameras)
    for cam, full in zip(cameras, full_views):
        lat = grender.view_geometry(mesh, cam, w, h)
        masks.append(lat.mask.float())
        assert lat.uv is not None  # the mesh has UVs (checked above)
        grids.append(ggrid.uv_to_grid(lat.uv))
        # Visibility from the full-resolution depth map (a depth test at latent resolution rejects almost every
        # inclined surface), then restricted to texels whose bilinear footprint in the latent is all foreground.
        tv = grender.instance_texel_view(mesh, size, full)  # every instance sharing texels counts
        inner = ggrid.erode(lat.mask, 1)
        g = ggrid.pixels_to_grid(tv.xy, cameras.width, cameras.height)
        px = ((g[..., 0] + 1) * 0.5 * w).floor().long().clamp(0, w - 1)
        py = ((g[..., 1] + 1) * 0.5 * h).floor().long().clamp(0, h - 1)
        visible_views.append(tv.visible & inner[py, px])
        similarity.append(tv.similarity)
        inverse_grid.append(g)
    weights = grender.similarity_softmax(torch.stack(similarity), torch.stack(visible_views), temperature,
                                         falloff)[:, None]
    visible = torch.stack(visible_views)[:, None]
    return LatentViews(
        mask=torch.stack(masks)[:, None],
        render_grid=torch.stack(grids).float(),
        inverse_grid=torch.stack(inverse_grid).float().reshape(len(cameras), size, size, 2),
        visible=visible,
        weights=weights.float(),
        covered=visible.any(dim=0, keepdim=True),
    )


@dataclass
class SamplerNoise:
    """All randomness of Algorithm 1, drawn up front so runs are reproducible per seed.

    Attributes:
        background: (N, C, h, w) z_bg at initialisation.
        eps_init: (N, C, h, w) eps_hat_{T+1}.
        steps: (K, N, C, h, w) eps_n of each step (step 0's is unused: sigma_{T+1} = 0).
    """

    background: torch.Tensor
    eps_init: torch.Tensor
    steps: torch.Tensor

    @staticmethod
    def generate(shape: tuple[int, int, int, int], steps: int, seed: int) -> SamplerNoise:
        g = torch.Generator(device="cpu").manual_seed(int(seed))
        bg = torch.randn(shape, generator=g)
        eps0 = torch.randn(shape, generator=g)
        per_step = torch.randn((steps, *shape), generator=g)
        return SamplerNoise(bg, eps0, per_step)

    def to(self, device, dtype) -> SamplerNoise:
        return SamplerNoise(self.background.to(device, dtype), self.eps_init.to(device, dtype),
                            self.steps.to(device, dtype))


def alpha_of(sigma: torch.Tensor | float) -> float:
    """Cumulative alpha of a k-diffusion sigma: 1 / (1 + sigma^2)."""
    s = float(sigma)
    return 1.0 / (1.0 + s * s)


def noise_scales(sigma: float, flow: bool = False) -> tuple[float, float]:
    """(a, b) of x = a x0 + b eps at ``sigma``: (1, sigma) for eps models, (1 - sigma, sigma) for flow matching."""
    return (1.0 - sigma, sigma) if flow else (1.0, sigma)


def ddim_sigma(alpha_prev: float, alpha_cur: float, eta: float) -> float:
    """DDIM noise of the step alpha_prev (noisier) -> alpha_cur: eta sqrt((1-a_cur)/(1-a_prev)) sqrt(1-a_prev/a_cur)."""
    if alpha_prev >= 1.0:
        return 0.0
    return (eta * math.sqrt(max((1 - alpha_cur) / (1 - alpha_prev), 0.0))
            * math.sqrt(max(1 - alpha_prev / alpha_cur, 0.0)))


def linear_time_sigmas(sigma_of_timestep, steps: int, t_max: float = 999.0) -> torch.Tensor:
    """The paper's linear time schedule on a float timestep axis: t_k = t_max (1 - k / steps), then sigma 0.

    ``sigma_of_timestep`` maps a (float) timestep tensor to sigma. Used by the oracle harness (a fixed SD1.5
    schedule); the nodes build their schedule from the host's ``model_sampling`` with :class:`NoiseSchedule`.
    """
    if steps < 1:
        raise SamplingError(f"steps must be >= 1, got {steps}")
    t = torch.linspace(t_max, 0.0, steps + 1, dtype=torch.float64)[:-1]
    s = torch.as_tensor(sigma_of_timestep(t.float())).double().reshape(-1)
    return torch.cat([s, s.new_zeros(1)])


@dataclass(frozen=True)
class NoiseSchedule:
    """The noise levels a model samples with, as read off the host's ``model_sampling`` (patches included).

    Attributes:
        name: what the schedule came from (for messages), e.g. ``"ModelSamplingDiscrete + EPS"``.
        grid: (L,) ascending sigmas of the discrete timesteps the model was trained on (1000 for SD, 50 for
            LCM; a flow model's shifted sigmas up to 1), or ``None`` for a continuous-time model.
        sigma_min, sigma_max: the model's sigma range.
        flow: the model adds noise as x = (1 - sigma) x0 + sigma eps (flow matching; :func:`noise_scales`).
    """

    name: str
    grid: torch.Tensor | None
    sigma_min: float
    sigma_max: float
    flow: bool = False

    def __post_init__(self):
        if not (math.isfinite(self.sigma_min) and math.isfinite(self.sigma_max) and 0 < self.sigma_min
                < self.sigma_max):
            raise SamplingError(f"{self.name}: sigma range ({self.sigma_min}, {self.sigma_max}) is not a finite "
                                "positive interval; this model's sampling type is not supported")
        if self.grid is not None:
            g = self.grid.double().reshape(-1)
            if g.numel() < 2 or not bool(torch.isfinite(g).all()) or not bool((g[1:] > g[:-1]).all()):
                raise SamplingError(f"{self.name}: the discrete sigma grid is not finite and increasing")
        if self.flow and self.sigma_max > 1.0 + 1e-6:
            raise SamplingError(f"{self.name}: a flow-matching sigma lies in [0, 1], this schedule reaches "
                                f"{self.sigma_max}")

    @property
    def num_timesteps(self) -> int | None:
        return None if self.grid is None else int(self.grid.numel())

    def linear_time(self, steps: int, strength: float = 1.0) -> torch.Tensor:
        """The paper's linear time schedule (K = ``steps`` model calls), then a final 0: (K + 1,) float64.

        Discrete models: integer timesteps t_k = round(L s (1 - k / K)) - 1 on the model's own grid, s =
        ``strength`` ("trailing" spacing: 999, 749, 499, 249 for K = 4 on SD; at s = 1 the first step is the
        model's sigma_max, so sampling starts from pure noise, zero-terminal-SNR included). Continuous models: the
        same fractions of the way through log-sigma from sigma_max to sigma_min (the host's ``percent_to_sigma``).
        ``strength`` < 1 is img2img: the last ``strength`` of the schedule, so a rendering is re-noised to the
        timestep L s - 1 (strength 0.35 on SD: t = 349) and the K steps spread over it.
        """
        if steps < 1:
            raise SamplingError(f"steps must be >= 1, got {steps}")
        if not 0.0 < strength <= 1.0:
            raise SamplingError(f"strength must lie in (0, 1], got {strength}")
        frac = 1.0 - strength + strength * torch.arange(steps, dtype=torch.float64) / steps
        if self.grid is not None:
            length = int(self.grid.shape[0])
            if steps > length:
                raise SamplingError(f"{self.name} has {length} timesteps; steps must be <= {length}, got {steps}")
            idx = (torch.floor(length * (1 - frac) + 0.5) - 1).long().clamp(0, length - 1)
            sig = self.grid.double()[idx]
        else:
            lo, hi = math.log(self.sigma_min), math.log(self.sigma_max)
            sig = torch.exp(hi + (lo - hi) * frac)
        return torch.cat([sig, sig.new_zeros(1)])


@dataclass
class KnownContent:
    """Existing texture that sampling keeps (local re-texturing), in each view's latent space.

    Attributes:
        latents: (N, C, h, w) the existing texture rendered into each view and encoded (the model's latent space).
        keep: (N, 1, h, w) in [0, 1], how much of each latent pixel is kept surface (0: editable or background).
    """

    latents: torch.Tensor
    keep: torch.Tensor

    def to(self, device, dtype) -> KnownContent:
        return KnownContent(self.latents.to(device, dtype), self.keep.to(device, dtype))

    def tie(self, foreground: torch.Tensor) -> torch.Tensor:
        """The x0 estimate of the foreground with the kept part replaced by the existing texture's latents."""
        return torch.lerp(foreground, self.latents, self.keep)


def texture_space_sampling(
    denoiser,
    sigmas: torch.Tensor,
    views: LatentViews,
    noise: SamplerNoise,
    align_weights: torch.Tensor,
    eta: float = 1.0,
    callback=None,
    check_interrupt=None,
    known: KnownContent | None = None,
    flow: bool = False,
) -> torch.Tensor:
    """Run Algorithm 1's denoising stage; return the final x0 of every view (N, C, h, w).

    Args:
        denoiser: ``denoiser(x, sigma) -> x0`` for the batch of N views (k-diffusion form; sigma a float).
        sigmas: (K + 1,) decreasing noise levels; K model calls (the last entry is usually 0).
        views: :class:`LatentViews` on the denoiser's device.
        noise: :class:`SamplerNoise` of shape (N, C, h, w) on the same device.
        align_weights: (K,) c(t) per step.
        eta: DDIM eta (paper: 1).
        callback: ``callback(k, x, x0, sigma)`` after each step (previews, progress).
        check_interrupt: called before each model call; raises to stop.
        known: existing texture to keep (:class:`KnownContent`): every step's foreground estimate is tied to it
            where it is kept, the way inpainting ties known pixels (x = known + noise of the step there), so the
            model paints the editable part in the context of the kept one; the caller blends the kept texels
            back at the end (``edit.keep_outside``).
        flow: the denoiser is a flow-matching model's (x = (1 - sigma) x0 + sigma eps, sigmas in (0, 1]; see
            the module docstring); False for eps models in k-diffusion form.
    """
    k_steps = int(sigmas.shape[0]) - 1
    if k_steps < 1:
        raise SamplingError(f"need at least one step (sigmas has {sigmas.shape[0]} entries)")
    if align_weights.shape[0] != k_steps:
        raise SamplingError(f"align_weights has {align_weights.shape[0]} values for {k_steps} steps")
    if noise.background.shape[0] != views.num_views:
        raise SamplingError(f"noise is for {noise.background.shape[0]} views, the cameras have {views.num_views}")
    if bool((sigmas[:-1] <= 0).any()):
        raise SamplingError("sigmas must be positive except the last")
    if flow and bool((sigmas > 1.0 + 1e-6).any()):
        raise SamplingError(f"flow-matching sigmas lie in [0, 1]; got up to {float(sigmas.max()):.4g}")
    if known is not None and (known.latents.shape != noise.background.shape
                              or known.keep.shape != views.mask.shape):
        raise SamplingError(f"known content {tuple(known.latents.shape)} / keep {tuple(known.keep.shape)} does not "
                            f"match the views {tuple(noise.background.shape)} / {tuple(views.mask.shape)}")
    m = views.mask
    # x0, eps and the aligned textures of the previous step (set by step 0, read from step 1 on)
    textures = x0_prev = eps_prev = torch.empty(0)
    alpha_prev = 1.0
    for k in range(k_steps):
        if check_interrupt is not None:
            check_interrupt()
        sigma = float(sigmas[k])
        a, b = noise_scales(sigma, flow)
        norm = math.sqrt(a * a + b * b)  # x = norm * z, the VP state
        alpha = a * a / (norm * norm)
        if k == 0:
            fg0 = known.tie(torch.zeros_like(noise.eps_init)) if known is not None else 0.0
            x = m * (a * fg0 + b * noise.eps_init) + (1 - m) * noise.background * norm
        else:
            s = ddim_sigma(alpha_prev, alpha, eta) * norm
            c_eps = math.sqrt(max(b * b - s * s, 0.0))
            fg = views.render(textures, x0_prev)
            if known is not None:
                fg = known.tie(fg)
            x = a * (m * fg + (1 - m) * x0_prev) + c_eps * eps_prev + s * noise.steps[k]
        x0 = denoiser(x, sigma)
        eps_prev = (x - a * x0) / b
        x0_prev = x0
        textures = views.align(views.inverse(x0), float(align_weights[k]))
        alpha_prev = alpha
        if callback is not None:
            callback(k, x, x0, sigma)
    return x0_prev
