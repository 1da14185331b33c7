"""Reprojection consistency: how much several views of one mesh disagree about the colour of the same surface point.

Each view's image is reprojected into the others through the mesh (depth-tested, on eroded silhouettes) and the
colours are compared on co-visible pixels. Applied to the sampler's decoded views before the merge it measures the
cross-view inconsistency the method's style consistency and dynamic alignment exist to remove; applied to renders
of a finished texture it is near zero up to resampling. (Not to be confused with :mod:`..diffusion.consistency`, the
style-consistency math inside the sampler.) Weight-free and CPU-only; bad inputs raise
:class:`~gtex_core.evaluation.coverage.QualityError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from .. import render as grender
from ..geometry import GTexMesh
from ..render.cameras import CameraSet
from ..render.raster import interpolate
from ..support import grid as ggrid
from .coverage import QualityError


@dataclass(frozen=True)
class PairConsistency:
    """Colour disagreement of view ``source`` reprojected into view ``target``.

    Attributes:
        mean_abs: mean |difference| over co-visible pixels and channels (0 = identical colours).
        rmse: root mean squared difference.
        covisible: number of co-visible pixels compared.
    """

    source: int
    target: int
    mean_abs: float
    rmse: float
    covisible: int


@dataclass
class ConsistencyReport:
    pairs: list[PairConsistency]
    error_maps: dict = field(default_factory=dict)  # (source, target) -> (H, W) mean |diff|, NaN off co-visible

    @property
    def mean_abs(self) -> float:
        """Co-visible-pixel-weighted mean over all pairs (NaN when no pair shares a pixel)."""
        used = [p for p in self.pairs if p.covisible]
        n = sum(p.covisible for p in used)
        return sum(p.mean_abs * p.covisible for p in used) / n if n else float("nan")

    @property
    def rmse(self) -> float:
        used = [p for p in self.pairs if p.covisible]
        n = sum(p.covisible for p in used)
        return math.sqrt(sum(p.rmse ** 2 * p.covisible for p in used) / n) if n else float("nan")


def _check_views(images: torch.Tensor, cameras: CameraSet, name: str = "images") -> None:
    if images.ndim != 4 or images.shape[-1] != 3 or images.shape[0] != len(cameras):
        raise QualityError(f"{name} must have shape (N={len(cameras)}, H, W, 3) in camera order, got "
                           f"{tuple(images.shape)}")


def reprojection_consistency(mesh: GTexMesh, cameras: CameraSet, images: torch.Tensor, pairs=None,
                             depth_tolerance: float = 0.02, erode: int = 1, keep_maps: bool = False,
                             ) -> ConsistencyReport:
    """Reproject every view into the others through the mesh and measure colour disagreement.

    For each ordered pair (source s, target t): every foreground pixel of view t whose surface point view s also
    sees (depth test, eroded silhouettes, facing the camera: the visibility of R^-1) takes view s's colour there by
    bilinear sampling and is compared with its own. Both directions are measured, since each view has its own
    co-visible pixels.

    Args:
        images: (N, H, W, 3) views in camera order at any resolution (the geometry is rendered at it).
        pairs: (source, target) index pairs; default all ordered pairs.
        keep_maps: keep each pair's (H, W) error map (for report images).
    """
    _check_views(images, cameras)
    n, h, w = images.shape[:3]
    if pairs is None:
        pairs = [(s, t) for t in range(n) for s in range(n) if s != t]
    for s, t in pairs:
        if not (0 <= s < n and 0 <= t < n) or s == t:
            raise QualityError(f"view pair ({s}, {t}) is not two different views of the {n}")
    views = [grender.view_geometry(mesh, cam, w, h) for cam in cameras]
    verts, faces = mesh.vertices, mesh.faces
    fg_eroded = [ggrid.erode(v.mask, erode) for v in views]
    points = {}  # target view -> (pixel indices, surface points, normals) of its eroded foreground
    for t in sorted({t for _, t in pairs}):
        sel = fg_eroded[t].reshape(-1).nonzero().squeeze(1)
        pos = interpolate(verts, faces, views[t].frags).reshape(-1, 3).index_select(0, sel)
        points[t] = (sel, pos.double(), views[t].normal.reshape(-1, 3).index_select(0, sel).double())
    out, maps = [], {}
    for s, t in pairs:
        sel, pos, nrm = points[t]
        ok, xy, _ = grender.visible_points(pos, nrm, views[s], depth_tolerance, erode)
        idx = sel[ok]
        if idx.numel() == 0:
            out.append(PairConsistency(s, t, float("nan"), float("nan"), 0))
            continue
        gxy = xy[ok].float()
        grid = ggrid.pixels_to_grid(gxy, w, h).reshape(1, 1, -1, 2)
        src = F.grid_sample(images[s].permute(2, 0, 1)[None].float(), grid, mode="bilinear",
                            padding_mode="border", align_corners=False)[0, :, 0].T
        own = images[t].reshape(-1, 3).float().index_select(0, idx)
        diff = src - own
        mean_abs = float(diff.abs().mean())
        out.append(PairConsistency(s, t, mean_abs, float(diff.pow(2).mean().sqrt()), int(idx.numel())))
        if keep_maps:
            m = torch.full((h * w,), float("nan"))
            m[idx] = diff.abs().mean(-1)
            maps[(s, t)] = m.reshape(h, w)
    return ConsistencyReport(out, maps)
