"""Seams: colour jumps of a texture across its UV chart boundaries.

A seam edge is a surface edge whose two faces place it at different UVs (neighbours on the surface, far apart in
the atlas). :func:`seam_report` samples both sides of every seam edge at the same surface distance and compares
them against the colour change a seamless texture shows over that distance inside the charts, so a ratio near 1
means the seams do not show; :func:`seam_map` draws the samples as a heat picture. :func:`edge_pairs` lists the
manifold edges with the faces and UVs on both sides. Weight-free and CPU-only; inputs it cannot use raise
:class:`~gtex_core.evaluation.coverage.QualityError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import render as grender
from ..geometry import GTexMesh
from .coverage import QualityError


@dataclass
class SeamReport:
    """Attributes:
        seam_mean: mean |colour difference| (over channels) between the two sides of UV seams, each side sampled
            at the same surface distance from the edge (``inset`` texels of the coarser side).
        expected_mean: what a texture without seams would give there: the colour change over the same
            distance measured inside each side's chart, next to the seam (sum of both sides).
        ratio: seam_mean / max(expected_mean, 1/255); about 1 means the seams do not show.
        seam_edges, samples: how many seam edges and sample points were measured.
        points: (S, 2, 2) UVs of each seam sample on its two sides; values: (S,) their difference (for maps).
    """

    seam_mean: float
    expected_mean: float
    ratio: float
    seam_edges: int
    samples: int
    points: torch.Tensor
    values: torch.Tensor


def edge_pairs(mesh: GTexMesh):
    """Manifold edges (shared by exactly two faces once vertices are welded by position).

    Returns (face a (E,), face b (E,), endpoints in a (E, 2), endpoints in b (E, 2), third vertex of a (E,), of b
    (E,)), endpoints as vertex ids in the same welded order on both sides."""
    weld = mesh.welded_vertex_ids
    faces = mesh.faces
    f = faces.shape[0]
    corners = torch.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], dim=1).reshape(-1, 2)  # (3F, 2)
    owner = torch.arange(f).repeat_interleave(3)
    third = torch.stack([faces[:, 2], faces[:, 0], faces[:, 1]], dim=1).reshape(-1)
    w = weld[corners]
    swap = w[:, 0] > w[:, 1]
    corners = torch.where(swap[:, None], corners.flip(1), corners)
    w = torch.where(swap[:, None], w.flip(1), w)
    key = w[:, 0] * (int(weld.max()) + 1) + w[:, 1]
    order = torch.argsort(key, stable=True)
    _, counts = torch.unique_consecutive(key[order], return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    two = starts[counts == 2]
    a, b = order[two], order[two + 1]
    return owner[a], owner[b], corners[a], corners[b], third[a], third[b]


def _uv_scale(mesh: GTexMesh, face: torch.Tensor) -> torch.Tensor:
    """(E,) surface length per UV unit of each of the (E,) faces (sqrt of 3D area over UV area)."""
    v = mesh.vertices.double()[mesh.faces[face]]
    t = mesh.require_uvs("seam measures").double()[mesh.faces[face]]
    a3 = torch.linalg.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]).norm(dim=1)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    auv = (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).abs()
    return (a3 / auv.clamp_min(1e-20)).sqrt()


def seam_report(mesh: GTexMesh, texture: torch.Tensor, samples_per_edge: int = 4, inset: float = 1.5,
                uv_tolerance_texels: float = 0.25) -> SeamReport:
    """Colour discontinuity across UV chart boundaries of a (T, T, 3) texture.

    A seam edge is a surface edge whose two faces place it at different UVs. Along each, ``samples_per_edge``
    points are taken on both sides at the same surface distance d from the edge (``inset`` texels of the coarser
    side, so bilinear sampling stays inside the charts) and compared. The expected difference of a seamless
    texture over that 2d is measured next to the seam: the colour change from d to 2d inside each side's chart.
    Charts at different texel densities are therefore compared at equal surface distances."""
    if texture.ndim != 3 or texture.shape[0] != texture.shape[1] or texture.shape[-1] != 3:
        raise QualityError(f"texture must have shape (T, T, 3), got {tuple(texture.shape)}")
    uv = mesh.require_uvs("the seam measure").double()
    size = texture.shape[0]
    fa, fb, ca, cb, ta, tb = edge_pairs(mesh)
    gap = torch.maximum((uv[ca[:, 0]] - uv[cb[:, 0]]).norm(dim=1), (uv[ca[:, 1]] - uv[cb[:, 1]]).norm(dim=1)) * size
    s = (gap > uv_tolerance_texels).nonzero().squeeze(1)
    fa, fb, ca, cb, ta, tb = fa[s], fb[s], ca[s], cb[s], ta[s], tb[s]
    scale_a, scale_b = _uv_scale(mesh, fa), _uv_scale(mesh, fb)
    dist = inset / size * torch.maximum(scale_a, scale_b)  # surface distance of the samples from the edge
    t = (torch.arange(samples_per_edge, dtype=torch.float64) + 0.5) / samples_per_edge

    def side(c, third, scale):
        p0, p1 = uv[c[:, 0]], uv[c[:, 1]]
        along = p1 - p0
        normal = torch.stack([-along[:, 1], along[:, 0]], dim=1)
        normal = normal / normal.norm(dim=1, keepdim=True).clamp_min(1e-20)
        normal = normal * torch.sign(((uv[third] - p0) * normal).sum(1, keepdim=True)).clamp_min(0) * 2 - normal
        step = (normal * (dist / scale)[:, None])[:, None]  # UV offset of surface distance `dist`, into the face
        pts = p0[:, None] + along[:, None] * t[None, :, None]
        near = grender.sample_texture(texture, (pts + step).float())
        far = grender.sample_texture(texture, (pts + 2 * step).float())
        return pts + step, near, (near - far).abs().mean(-1)

    pa, col_a, step_a = side(ca, ta, scale_a)
    pb, col_b, step_b = side(cb, tb, scale_b)
    vals = (col_a - col_b).abs().mean(-1)
    seam_mean = float(vals.mean()) if vals.numel() else 0.0
    expected = float((step_a + step_b).mean()) if vals.numel() else 0.0
    ratio = seam_mean / max(expected, 1.0 / 255.0)
    return SeamReport(seam_mean, expected, ratio, int(s.numel()), int(vals.numel()),
                      torch.stack([pa, pb], dim=2).reshape(-1, 2, 2).float(), vals.reshape(-1).float())


def seam_map(texture: torch.Tensor, report: SeamReport, scale: float = 0.25) -> torch.Tensor:
    """(T, T, 3) picture of a (T, T, 3) texture: darkened, each seam sample drawn on both sides in a heat colour
    (yellow -> red as the difference grows to ``scale``)."""
    size = texture.shape[0]
    out = texture.float().cpu() * 0.35
    if report.values.numel() == 0:
        return out
    pts = report.points.reshape(-1, 2)
    vals = report.values.repeat_interleave(2)
    px = (pts[:, 0] * size).long().clamp(0, size - 1)
    py = ((1 - pts[:, 1]) * size).long().clamp(0, size - 1)
    heat = torch.zeros(size * size)
    heat.scatter_reduce_(0, py * size + px, vals, reduce="amax")
    hit = torch.zeros(size * size, dtype=torch.bool)
    hit[py * size + px] = True
    t = (heat / scale).clamp(0, 1)
    colour = torch.stack([torch.ones_like(t), 1 - t, torch.zeros_like(t)], dim=-1)
    return torch.where(hit.reshape(size, size, 1), colour.reshape(size, size, 3), out)
