"""Views of a refinement epoch that do not interact, painted in one model call.

A refinement epoch paints its views one after another: each reads the texture (its rendering) and writes some
texels back. When the views painted before a view write nothing it reads or writes, it sees the same texture
and the same blank area either way, so painting them together is painting them in turn (and every other view's
blank area only shrinks meanwhile, so the order is kept). :func:`independent_prefix` takes the longest run of
such views in an epoch's fixed order (img2img: the cameras'), the sequential result exactly;
:func:`independent_group` lets an epoch that chooses its order (inpainting: by blank area) put together views
that do not interact either way, the first of its order and any later ones that fit. ``overlap`` > 0 lets a
view join when its conflicts are at most that share of the texels it writes (an approximation the benchmarks
measure).

Shapes: texel masks (T, T) bool.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import render as grender
from ..errors import GTexError
from ..support import grid as ggrid


class ViewBatchError(GTexError):
    """Invalid batching settings."""


@dataclass(frozen=True)
class TexelAccess:
    """What painting one view does to the texture: the texels it reads and the texels it writes."""

    reads: torch.Tensor  # (T, T) bool
    writes: torch.Tensor  # (T, T) bool

    def conflicts_after(self, earlier: TexelAccess) -> int:
        """Texels ``earlier`` (painted before this view in the sequential order) writes and this view reads or
        writes: what would make painting the two together differ from painting them in turn. (What this view
        writes and ``earlier`` reads does not matter: ``earlier`` has read it before either way.)"""
        return int((earlier.writes & (self.reads | self.writes)).sum())


def texel_footprint(view: grender.ViewGeometry, size: int) -> torch.Tensor:
    """(T, T) bool: the texels the rendering of ``view`` may read: both neighbours, on each axis, of every
    foreground pixel's lookup in :func:`render.sample_texture` (bilinear, ``align_corners`` False, border
    padding), a superset of the texels with a non-zero weight."""
    if view.uv is None:
        raise ViewBatchError("the mesh has no UVs, which rendering a texture needs; unwrap it first (uv.unwrap).")
    grid = ggrid.uv_to_grid(view.uv[view.mask]).float()  # (K, 2) x, y in [-1, 1]
    pixel = ((grid + 1.0) * size - 1.0) / 2.0  # align_corners=False
    low = pixel.clamp(0, size - 1).floor().long()  # border padding clamps the coordinate first
    high = (low + 1).clamp(max=size - 1)
    footprint = torch.zeros((size, size), dtype=torch.bool, device=grid.device)
    for x in (low[:, 0], high[:, 0]):
        for y in (low[:, 1], high[:, 1]):
            footprint[y, x] = True
    return footprint


def independent_group(order: list[int], access, overlap: float = 0.0, limit: int | None = None) -> list[int]:
    """The batch an epoch that may choose its order paints next (inpainting: by blank area): the first view of
    ``order``, then every later one (in order, at most ``limit`` in all) whose conflicts with the batch, both ways
    (:meth:`TexelAccess.conflicts_after`), are at most ``overlap`` times the texels it writes. The views that do
    not fit wait for a later batch. With ``overlap`` 0 the views of a batch do not interact at all, so painting
    them together is painting them one after another, in any order."""
    return _grow(order, access, overlap, limit, both_ways=True, prefix=False)


def independent_prefix(order: list[int], access, overlap: float = 0.0, limit: int | None = None) -> list[int]:
    """The longest prefix of ``order`` (at most ``limit`` views) whose views are independent: the conflicts of
    each with the ones before it (:meth:`TexelAccess.conflicts_after`) at most ``overlap`` times the texels it
    writes (0: none, exactly the sequential result). For epochs with a fixed order (img2img: the cameras')."""
    return _grow(order, access, overlap, limit, both_ways=False, prefix=True)


def _grow(order: list[int], access, overlap: float, limit: int | None, both_ways: bool, prefix: bool) -> list[int]:
    """Add the views of ``order`` to a batch while they fit (see the two callers); ``prefix`` stops at the first
    that does not, else it is left for a later batch. ``access`` may be a mapping that computes lazily: only the
    views looked at are asked for. Never empty when ``order`` is not."""
    if not 0.0 <= overlap <= 1.0:  # also refuses NaN
        raise ViewBatchError(f"overlap must be a share in [0, 1], got {overlap}")
    if limit is not None and limit < 1:
        raise ViewBatchError(f"a batch holds at least one view, got limit {limit}")
    group: list[int] = []
    for view in order:
        if limit is not None and len(group) >= limit:
            break
        mine = access[view]
        conflicts = sum(mine.conflicts_after(access[g]) + (access[g].conflicts_after(mine) if both_ways else 0)
                        for g in group)
        if not group or conflicts <= overlap * int(mine.writes.sum()):
            group.append(view)
        elif prefix:
            break
    return group
