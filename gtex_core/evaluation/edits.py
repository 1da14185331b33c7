"""Measures of a local re-texturing result: are the kept texels untouched, is the edited region right, and is
there a seam where the two meet. Used by ``benchmarks/bench_edit.py`` and the edit tests."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import render as grender
from ..geometry import GTexMesh
from ..refine import edit as gedit
from ..render import cameras as gcam
from .metrics import psnr


@dataclass
class EditMeasures:
    """Attributes:
        kept_max_change: largest change of a kept texel (mask 0), in 8-bit steps (0: untouched).
        kept_psnr: PSNR of the kept texels against the existing texture (inf when untouched).
        edited_psnr: PSNR of the fully editable texels (mask 1) against the ground truth.
        edge_ratio: mean colour step between neighbouring texels across the mask's edge (the band where the
            feathered mask lies between 0.05 and 0.95, or the texels either side of a hard edge) over the mean step
            inside the editable region; near 1 means no seam along the edge.
    """

    kept_max_change: float
    kept_psnr: float
    edited_psnr: float
    edge_ratio: float


def _steps(texture: torch.Tensor, charts: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """|colour difference| of horizontal and vertical texel neighbours inside charts, with their pair masks."""
    dx = (texture[:, 1:] - texture[:, :-1]).abs().mean(-1)
    dy = (texture[1:] - texture[:-1]).abs().mean(-1)
    return dx, dy, charts[:, 1:] & charts[:, :-1], charts[1:] & charts[:-1]


def edit_measures(result: torch.Tensor, original: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor,
                  charts: torch.Tensor) -> EditMeasures:
    """``result``, ``original``, ``truth``: (T, T, 3); ``mask`` (T, T) edit mask; ``charts`` (T, T) bool."""
    kept = charts & (mask == 0)
    edited = charts & (mask >= 1)
    change = (result - original).abs().amax(-1)[kept]
    kept_max = float(change.max()) * 255 if change.numel() else 0.0
    kept_psnr = psnr(result[kept], original[kept]) if kept.any() else float("inf")
    edited_psnr = psnr(result[edited], truth[edited]) if edited.any() else float("nan")
    dx, dy, px, py = _steps(result, charts)
    band = (mask > 0.05) & (mask < 0.95)
    if not bool(band.any()):  # a hard edge: the texel pairs that cross it
        hard = mask >= 0.5
        bx, by = hard[:, 1:] != hard[:, :-1], hard[1:] != hard[:-1]
    else:
        bx, by = band[:, 1:] | band[:, :-1], band[1:] | band[:-1]
    ix, iy = edited[:, 1:] & edited[:, :-1], edited[1:] & edited[:-1]

    def mean(values_x, values_y, sel_x, sel_y):
        v = torch.cat([values_x[sel_x], values_y[sel_y]])
        return float(v.mean()) if v.numel() else float("nan")

    edge = mean(dx, dy, bx & px, by & py)
    inside = mean(dx, dy, ix & px, iy & py)
    return EditMeasures(kept_max, kept_psnr, edited_psnr, edge / max(inside, 1e-6))


def disc_on_front_view(mesh: GTexMesh, size: int, texture_size: int, radius: float = 0.22,
                       center: tuple[float, float] = (0.5, 0.45)) -> torch.Tensor:
    """The benchmark's stroke: a filled disc (``radius`` of the view's width) drawn on the front view of the
    paper's sampling set, lifted into the texture: (T, T)."""
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, size, size, name="sampling")
    yy, xx = torch.meshgrid(torch.arange(size) + 0.5, torch.arange(size) + 0.5, indexing="ij")
    disc = (((xx / size - center[0]) ** 2 + (yy / size - center[1]) ** 2) <= radius ** 2).float()
    return gedit.lift_view_mask(mesh, cams[0], disc, texture_size)


def damaged(texture: torch.Tensor, mask: torch.Tensor, value: float = 0.5) -> torch.Tensor:
    """The ground truth with its editable region painted over (the "old" texture an edit starts from)."""
    return torch.where(mask[..., None] > 0, torch.full_like(texture, value), texture)


def charts_of(mesh: GTexMesh, size: int) -> torch.Tensor:
    return grender.texel_geometry(mesh, size).mask
