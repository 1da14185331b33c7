"""Dynamic alignment between the per-view latent textures (paper Sec. 3.3.1) and its schedules c(t).

After every denoising step the N latent textures are reduced to a uniform texture (Eq. 7, the similarity-softmax
weighted sum) and each view's texture is blended towards it with weight c(t_i) (Eq. 8). The paper only says c is
weak early, strong mid-term and weak late; :class:`AlignSchedule` makes that shape concrete and adjustable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import GTexError


class ScheduleError(GTexError):
    """Invalid schedule parameters; the message names the input and the fix."""


SHAPES = ("paper", "constant", "list")


@dataclass(frozen=True)
class AlignSchedule:
    """c over the denoising steps (the GTEX_ALIGN_SCHEDULE value).

    Shapes:
        "paper": ``low`` at the start, a cosine ramp up to ``high`` reached at progress ``rise_end``, ``high``
            until ``fall_start``, a cosine ramp down to ``low`` at the end. Progress runs from 0 (first step,
            pure noise) to 1 (last step).
        "constant": ``high`` at every step.
        "list": ``values`` given per step (resampled linearly when the step count differs).
    """

    shape: str = "paper"
    low: float = 0.1
    high: float = 0.9
    rise_end: float = 0.3
    fall_start: float = 0.7
    values: tuple[float, ...] = ()

    def validate(self) -> None:
        if self.shape not in SHAPES:
            raise ScheduleError(f"schedule shape must be one of {SHAPES}, got '{self.shape}'")
        for name in ("low", "high"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ScheduleError(f"{name} must lie in [0, 1], got {v}")
        if self.shape == "paper" and not 0.0 <= self.rise_end <= self.fall_start <= 1.0:
            raise ScheduleError(
                f"need 0 <= rise_end <= fall_start <= 1, got rise_end={self.rise_end}, fall_start={self.fall_start}"
            )
        if self.shape == "list":
            if not self.values:
                raise ScheduleError("schedule shape 'list' needs at least one value, e.g. '0.1, 0.5, 0.9, 0.5'")
            bad = [v for v in self.values if not 0.0 <= v <= 1.0]
            if bad:
                raise ScheduleError(f"list values must lie in [0, 1], got {bad[0]}")

    def weights(self, steps: int) -> torch.Tensor:
        """(steps,) float64 c for denoising steps 0 (first) .. steps - 1 (last)."""
        self.validate()
        if steps < 1:
            raise ScheduleError(f"steps must be >= 1, got {steps}")
        p = torch.linspace(0.0, 1.0, steps, dtype=torch.float64) if steps > 1 else torch.zeros(1, dtype=torch.float64)
        if self.shape == "constant":
            return torch.full((steps,), float(self.high), dtype=torch.float64)
        if self.shape == "list":
            v = torch.tensor(self.values, dtype=torch.float64)
            if len(v) == steps:
                return v
            if len(v) == 1:
                return v.expand(steps).clone()
            src = torch.linspace(0.0, 1.0, len(v), dtype=torch.float64)
            idx = torch.searchsorted(src, p.clamp(0, 1), right=True).clamp(1, len(v) - 1)
            w = (p - src[idx - 1]) / (src[idx] - src[idx - 1])
            return v[idx - 1] + w * (v[idx] - v[idx - 1])
        lo, hi = self.low, self.high
        out = torch.full((steps,), hi, dtype=torch.float64)
        for k, pk in enumerate(p.tolist()):
            if pk < self.rise_end:
                r = pk / self.rise_end
                out[k] = lo + (hi - lo) * 0.5 * (1 - math.cos(math.pi * r))
            elif pk > self.fall_start:
                r = (pk - self.fall_start) / max(1.0 - self.fall_start, 1e-12)
                out[k] = hi + (lo - hi) * 0.5 * (1 - math.cos(math.pi * r))
        return out


def uniform_texture(textures: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Eq. 7: z_unitex = sum_n softmax(R^-1(N_n)) * z_tex_n.

    Args:
        textures: (N, C, T, T) per-view latent textures.
        weights: (N, 1, T, T) softmax merge weights (zero where a view does not see a texel; sum 1 where any does).
    Returns:
        (C, T, T)
    """
    if textures.ndim != 4 or weights.shape != (textures.shape[0], 1, *textures.shape[2:]):
        raise ScheduleError(f"textures (N, C, T, T) and weights (N, 1, T, T) must match, got {tuple(textures.shape)} "
                         f"and {tuple(weights.shape)}")
    return (textures * weights).sum(dim=0)


def dynamic_align(textures: torch.Tensor, visible: torch.Tensor, weights: torch.Tensor, c: float) -> torch.Tensor:
    """Eq. 8 on the texels each view sees: c * z_unitex + (1 - c) * z_tex_n.

    Texels a view does not see take z_unitex (the view holds no estimate of its own there), texels no view sees
    stay zero. Shapes: textures (N, C, T, T), visible (N, 1, T, T) bool, weights (N, 1, T, T); returns (N, C, T, T).
    """
    uni = uniform_texture(textures, weights)[None]
    blended = c * uni + (1.0 - c) * textures
    return torch.where(visible, blended, uni.expand_as(textures))


def plot_schedule(weights: torch.Tensor, width: int = 512, height: int = 256) -> torch.Tensor:
    """(H, W, 3) float image of c over the steps (first step left), for the schedule node's preview."""
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(img)
    left, right, top, bottom = 36, width - 12, 12, height - 28
    draw.rectangle([left, top, right, bottom], outline=(160, 160, 160))
    for frac in (0.25, 0.5, 0.75):
        y = bottom - frac * (bottom - top)
        draw.line([left, y, right, y], fill=(225, 225, 225))
    draw.text((4, top - 4), "1.0", fill=(90, 90, 90))
    draw.text((4, bottom - 8), "0.0", fill=(90, 90, 90))
    draw.text((left, bottom + 8), "first step", fill=(90, 90, 90))
    draw.text((right - 52, bottom + 8), "last step", fill=(90, 90, 90))
    w = [float(v) for v in weights]
    n = len(w)
    pts = [(left + (right - left) * (k / max(n - 1, 1)), bottom - v * (bottom - top)) for k, v in enumerate(w)]
    if n > 1:
        draw.line(pts, fill=(30, 90, 200), width=3)
    for x, y in pts:
        draw.ellipse([x - 3, y - 3, x + 3, y + 3], fill=(30, 90, 200))
    import numpy as np

    return torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0)
