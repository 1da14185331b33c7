"""Texels no camera painted: give them the colour of painted surface nearby, so nothing reads as black.

A bake leaves 0 in the chart texels no view saw (occluded folds, grazing strips, the underside) and in the gutters
between charts. Black there shows in the GLB, is sampled into the neighbouring texels by bilinear filtering (the dark
seams along chart borders), and darkens the renders the refinement stages start from. :func:`fill_unpainted` fills
the unpainted chart texels from painted texels near them *on the surface* (3D cells, finest first, so a texel takes
the colour of the painted surface around it even across UV seams), then extends the charts into the gutters
(:func:`gtex_core.uv.fill_gutters`). Painted texels never change.
"""

from __future__ import annotations

import torch

from .. import render as grender
from ..errors import GTexError
from ..geometry import GTexMesh
from . import layout as guv

#: Cells per axis of the normalised bounding cube, finest first; a texel takes the mean colour of the painted
#: texels in the finest cell around it that holds any (1 = the whole mesh).
CELL_LEVELS = (256, 128, 64, 32, 16, 8, 4, 2, 1)
#: The colour of a chart texel when nothing on the mesh is painted.
NEUTRAL = 0.5


class FillError(GTexError):
    """Mismatched texture and mask shapes."""


def fill_unpainted(mesh: GTexMesh, texture: torch.Tensor, painted: torch.Tensor,
                   gutters: bool = True) -> torch.Tensor:
    """Fill the chart texels of ``texture`` outside ``painted`` from painted texels nearby on the surface.

    Args:
        mesh: the mesh with UVs the texture belongs to.
        texture: (T, T, C) texture (any C: RGB, or a latent texture).
        painted: (T, T) bool, texels that hold real colour (a bake's coverage).
        gutters: also fill the texels outside the charts (nearest chart colour, then push-pull).
    Returns:
        (T, T, C) texture, equal to ``texture`` on ``painted`` (inside the charts or not).
    """
    if texture.ndim != 3 or tuple(painted.shape) != tuple(texture.shape[:2]):
        raise FillError(f"texture (T, T, C) and painted mask (T, T) must match, got {tuple(texture.shape)} and "
                        f"{tuple(painted.shape)}")
    size = int(texture.shape[0])
    geo = grender.texel_geometry(mesh, size)
    device = texture.device
    chart = geo.mask.to(device)
    given = painted.to(device).bool()  # kept as they are, even outside the charts
    painted = given & chart
    out = texture.clone()
    todo = chart & ~painted
    if bool(todo.any()):
        pos = geo.position.to(device)[chart].double()  # (K, 3) in the normalised cube [-1, 1]^3
        flat = out.reshape(-1, out.shape[-1])
        chart_idx = chart.reshape(-1).nonzero().squeeze(1)
        src = painted.reshape(-1)[chart_idx]
        dst = ~src
        if not bool(src.any()):
            flat[chart_idx[dst]] = NEUTRAL
        else:
            colours = flat[chart_idx[src]].double()
            pending = torch.ones(int(dst.sum()), dtype=torch.bool, device=device)
            values = torch.zeros((int(dst.sum()), out.shape[-1]), dtype=torch.float64, device=device)
            for res in CELL_LEVELS:
                # compact cell ids (a dense res^3 grid would be gigabytes at the finest level)
                cell = torch.unique(_cell_ids(pos, res), return_inverse=True)[1]
                n_cells = int(cell.max()) + 1
                sums = torch.zeros((n_cells, out.shape[-1]), dtype=torch.float64, device=device)
                counts = torch.zeros(n_cells, dtype=torch.float64, device=device)
                sums.index_add_(0, cell[src], colours)
                counts.index_add_(0, cell[src], torch.ones_like(colours[:, 0]))
                mine = cell[dst]
                hit = pending & (counts[mine] > 0)
                values[hit] = sums[mine[hit]] / counts[mine[hit], None]
                pending &= ~hit
                if not bool(pending.any()):
                    break
            flat[chart_idx[dst]] = values.to(out.dtype)
    if gutters:
        out = guv.fill_gutters(out, chart | given)
    return out


def _cell_ids(pos: torch.Tensor, res: int) -> torch.Tensor:
    ijk = ((pos + 1.0) * 0.5 * res).floor().long().clamp(0, res - 1)
    return (ijk[:, 0] * res + ijk[:, 1]) * res + ijk[:, 2]
