"""Exact pure-torch triangle rasterizer (CPU and CUDA).

Why it is exact (against a float64 ray cast) and fast (~0.04 s per 512² view of a 70k-face scan on 2 cores):
candidate pixels come from per-face integer bounding boxes in chunks; edge functions are evaluated relative to each
face's first vertex (absolute pixel coordinates crack on sub-pixel triangles); the depth test is one
``scatter_reduce(amin)`` over an int64 key ``quantised depth << 32 | face id``; barycentrics and depth of each
winning face are then recomputed in float64 and made perspective-correct.

Pixel (i, j) has its centre at (i + 0.5, j + 0.5) in pixel coordinates; row 0 is the top of the image. Triangles
are two-sided (no back-face culling: open meshes show their inside). Triangles with a vertex behind the camera
are skipped (cameras orbit outside the unit sphere, so this never happens for normalised meshes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import GTexError
from .cameras import Camera

_NEAR = 1e-6
_KEY_EMPTY = torch.iinfo(torch.int64).max
# Quantised depth fits 31 bits with headroom: float32 rounding at the top level can never overflow the key.
_DEPTH_LEVELS = 1 << 30
DEFAULT_CHUNK = 1 << 22  # candidate pixels per chunk; ~0.4 GB of temporaries at most


class RasterError(GTexError):
    """Rasterizer inputs of the wrong shape; the message names the input and the expected shape."""


@dataclass
class Fragments:
    """Per-pixel rasterization result for one view.

    Attributes:
        face_id: (H, W) int64, index of the visible face, -1 for background.
        bary: (H, W, 3) float32 perspective-correct barycentrics of the visible face (0 on background).
        depth: (H, W) float32 distance along the view axis, +inf on background.
    """

    face_id: torch.Tensor
    bary: torch.Tensor
    depth: torch.Tensor

    @property
    def mask(self) -> torch.Tensor:
        """(H, W) bool foreground."""
        return self.face_id >= 0


def _face_coefficients(xy: torch.Tensor, faces: torch.Tensor, width: int, height: int,
                       depth: torch.Tensor | None, perspective: bool = True):
    """Per-face bounding boxes and affine coefficients (float64) for every face.

    For the pixel at column x0 + c, row y0 + r of a face's bounding box (x0, y0), the screen-space barycentrics
    b1, b2 and a depth key h (smaller = nearer: -1/z for perspective, z for orthographic) are affine in (c, r):
    ``k = A_k * c + B_k * r + C_k``. Coefficients relative to the box origin keep float32 evaluation exact to
    ~1e-6 px however large the image (absolute pixel coordinates would crack sub-pixel triangles).

    Returns:
        coef: (F, 11) float64 [A1, B1, C1, A2, B2, C2, Ah, Bh, Ch, x0, y0];
        ok: (F,) bool, faces that can cover a pixel centre; bw, bh: (F,) int64 box size (0 when not ok).
    """
    xy = xy.double()
    p0, p1, p2 = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    area = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    pmin = torch.minimum(torch.minimum(p0, p1), p2)
    pmax = torch.maximum(torch.maximum(p0, p1), p2)
    # Pixel centres c = i + 0.5 inside [min, max]  <=>  ceil(min - 0.5) <= i <= floor(max - 0.5).
    x0 = torch.ceil(pmin[:, 0] - 0.5).clamp(min=0)
    y0 = torch.ceil(pmin[:, 1] - 0.5).clamp(min=0)
    x1 = torch.floor(pmax[:, 0] - 0.5).clamp(max=width - 1)
    y1 = torch.floor(pmax[:, 1] - 0.5).clamp(max=height - 1)
    ok = (x1 >= x0) & (y1 >= y0) & (area.abs() > 1e-12) & torch.isfinite(area)
    if depth is not None:
        ok &= (depth[faces] > _NEAR).all(dim=1)
    inv = torch.where(ok, 1.0 / torch.where(ok, area, torch.ones_like(area)), torch.zeros_like(area))
    ox, oy = x0 + 0.5 - p0[:, 0], y0 + 0.5 - p0[:, 1]
    a1, bb1, c1 = inv * e2[:, 1], -inv * e2[:, 0], inv * (ox * e2[:, 1] - oy * e2[:, 0])
    a2, bb2, c2 = -inv * e1[:, 1], inv * e1[:, 0], inv * (e1[:, 0] * oy - e1[:, 1] * ox)
    if depth is None:
        h = torch.zeros((faces.shape[0], 3), dtype=torch.float64, device=xy.device)
    else:
        d = depth.double()[faces]
        h = -1.0 / d.clamp_min(_NEAR) if perspective else d
    dh1, dh2 = h[:, 1] - h[:, 0], h[:, 2] - h[:, 0]
    ah, bh, ch = a1 * dh1 + a2 * dh2, bb1 * dh1 + bb2 * dh2, h[:, 0] + c1 * dh1 + c2 * dh2
    coef = torch.stack([a1, bb1, c1, a2, bb2, c2, ah, bh, ch, x0, y0], dim=1)
    bw = torch.where(ok, x1 - x0 + 1, torch.zeros_like(x0)).long()
    bh_ = torch.where(ok, y1 - y0 + 1, torch.zeros_like(y0)).long()
    return coef, ok, bw, bh_


#: Faces whose box is at least this many columns wide are walked row by row between their edges
#: (:func:`_span_candidates`); narrower ones box by box (:func:`_box_candidates`), where a row's bounds would cost
#: more than the few pixels they save.
SPAN_MIN_WIDTH = 6


def _candidates(xy, faces, width, height, depth=None, chunk=DEFAULT_CHUNK, strict=False, perspective=True):
    """Yield (face index, pixel index, depth key) of pixel centres inside faces, chunk by chunk.

    ``strict`` excludes centres on an edge (used to count overlaps without counting shared edges twice).
    """
    coef_all, ok, bw_all, bh_all = _face_coefficients(xy, faces, width, height, depth, perspective)
    wide = ok & (bw_all >= SPAN_MIN_WIDTH)
    for idx, walk in (((ok & ~wide).nonzero().squeeze(1), _box_candidates),
                      (wide.nonzero().squeeze(1), _span_candidates)):
        if idx.numel():
            yield from walk(coef_all, idx, bw_all, bh_all, width, chunk, strict)


def _inside(b1, b2, strict: bool):
    if strict:
        eps = 1e-6
        return (b1 > eps) & (b2 > eps) & (b1 + b2 < 1.0 - eps)
    return (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1.0)


def _box_candidates(coef_all, idx, bw_all, bh_all, width, chunk, strict):
    """The candidates of faces ``idx``: every pixel of each face's box, tested."""
    device = coef_all.device
    coef32 = coef_all[idx].float()
    bwf = bw_all[idx].float()
    counts = bw_all[idx] * bh_all[idx]
    ends = torch.cumsum(counts, 0)
    n_faces = idx.numel()
    start = 0
    while start < n_faces:
        base = int(ends[start - 1]) if start > 0 else 0
        # Take faces until the chunk is full (at least one face, however large).
        stop = int(torch.searchsorted(ends, torch.tensor(base + chunk, device=device), right=True))
        stop = max(stop, start + 1)
        c = counts[start:stop]
        total = int(ends[stop - 1]) - base
        lf = torch.repeat_interleave(torch.arange(start, stop, device=device), c)
        local = (torch.arange(base, base + total, device=device) - (ends - counts)[lf]).float()
        w = bwf[lf]
        row = torch.floor((local + 0.5) / w)
        col = local - row * w
        k = coef32.index_select(0, lf)
        b1 = torch.addcmul(torch.addcmul(k[:, 2], k[:, 0], col), k[:, 1], row)
        b2 = torch.addcmul(torch.addcmul(k[:, 5], k[:, 3], col), k[:, 4], row)
        inside = _inside(b1, b2, strict)
        keep = inside.nonzero().squeeze(1)
        lk, ck, rk = lf[keep], col[keep], row[keep]
        kk = k[keep]
        hk = torch.addcmul(torch.addcmul(kk[:, 8], kk[:, 6], ck), kk[:, 7], rk)
        pix = (kk[:, 10] + rk).long() * width + (kk[:, 9] + ck).long()
        yield idx[lk], pix, hk
        start = stop


def _spans(coef: torch.Tensor, bw: torch.Tensor, bh: torch.Tensor, idx: torch.Tensor):
    """Each row of each face's box, trimmed to the columns its pixel centres can cover: the bounds of the three
    edge functions solved in float64, one column of margin each side (the exact test decides there). Returns, per
    span, the face (index into ``idx``), its row in the box, its first column, its column count and its face's
    coefficients (float64, :func:`_face_coefficients`)."""
    rows_per_face = bh[idx]
    face = torch.repeat_interleave(torch.arange(idx.numel(), device=coef.device), rows_per_face)
    first = torch.cumsum(rows_per_face, 0) - rows_per_face
    row = (torch.arange(face.numel(), device=coef.device) - first[face]).double()
    k = coef[idx].index_select(0, face)
    width = bw[idx].index_select(0, face).double()
    lo = torch.zeros_like(row)
    hi = width - 1
    # b1 = A1 c + K1 >= 0, b2 = A2 c + K2 >= 0, 1 - b1 - b2 = -(A1 + A2) c + 1 - K1 - K2 >= 0
    k1, k2 = k[:, 1] * row + k[:, 2], k[:, 4] * row + k[:, 5]
    for a, kk in ((k[:, 0], k1), (k[:, 3], k2), (-(k[:, 0] + k[:, 3]), 1.0 - k1 - k2)):
        steep = a.abs() > 1e-9  # a near-vertical edge bounds nothing here; the exact test still applies
        bound = -kk / torch.where(steep, a, torch.ones_like(a))
        lo = torch.where(steep & (a > 0), torch.maximum(lo, torch.ceil(bound) - 1), lo)
        hi = torch.where(steep & (a < 0), torch.minimum(hi, torch.floor(bound) + 1), hi)
    count = (hi - lo + 1).clamp_min(0).long()
    return face, row, lo.long(), count, k


def _span_candidates(coef_all, idx, bw_all, bh_all, width, chunk, strict):
    """The candidates of faces ``idx``: the pixels of each face's rows between its edges (:func:`_spans`), about the
    pixels it covers plus two a row, each tested as :func:`_box_candidates` tests them."""
    device = coef_all.device
    face, row, col0, count, k = _spans(coef_all, bw_all, bh_all, idx)
    kept = (count > 0).nonzero().squeeze(1)
    face, row, col0, count, k = face[kept], row[kept], col0[kept], count[kept], k[kept]
    # per span: b_i = A_i c + K_i and the depth key likewise, with K_i at the span's row; the pixel index of c = 0
    table = torch.stack([k[:, 0], k[:, 1] * row + k[:, 2], k[:, 3], k[:, 4] * row + k[:, 5],
                         k[:, 6], k[:, 7] * row + k[:, 8]], dim=1).float()
    base = (k[:, 10].long() + row.long()) * width + k[:, 9].long()
    ends = torch.cumsum(count, 0)
    n_spans = count.numel()
    start = 0
    while start < n_spans:
        offset = int(ends[start - 1]) if start > 0 else 0
        stop = max(int(torch.searchsorted(ends, torch.tensor(offset + chunk, device=device), right=True)), start + 1)
        c = count[start:stop]
        total = int(ends[stop - 1]) - offset
        span = torch.repeat_interleave(torch.arange(start, stop, device=device), c)
        col = (torch.arange(offset, offset + total, device=device) - (ends - count).index_select(0, span)
               + col0.index_select(0, span)).float()
        t = table.index_select(0, span)
        b1 = torch.addcmul(t[:, 1], t[:, 0], col)
        b2 = torch.addcmul(t[:, 3], t[:, 2], col)
        inside = _inside(b1, b2, strict)
        keep = inside.nonzero().squeeze(1)
        sk, ck = span[keep], col[keep]
        tk = t[keep]
        hk = torch.addcmul(tk[:, 5], tk[:, 4], ck)
        pix = base.index_select(0, sk) + ck.long()
        yield idx.index_select(0, face.index_select(0, sk)), pix, hk
        start = stop


def _exact_bary(xy, depth, faces, face_id, width, height, perspective):
    """Float64 perspective-correct barycentrics and depth for the winning face of each pixel."""
    flat = face_id.reshape(-1)
    pix = (flat >= 0).nonzero().squeeze(1)
    fids = flat[pix]
    coef, _, _, _ = _face_coefficients(xy, faces, width, height, None)
    # one gather per pixel: each face's edge functions in absolute pixel coordinates (float64 keeps them exact)
    # and its vertices' depths
    x0, y0 = coef[:, 9], coef[:, 10]
    table = torch.stack([coef[:, 0], coef[:, 1], coef[:, 2] - coef[:, 0] * x0 - coef[:, 1] * y0,
                         coef[:, 3], coef[:, 4], coef[:, 5] - coef[:, 3] * x0 - coef[:, 4] * y0], dim=1)
    table = torch.cat([table, depth.double()[faces]], dim=1).index_select(0, fids)
    px, py = (pix % width).double(), (pix // width).double()
    b1 = torch.addcmul(torch.addcmul(table[:, 2], table[:, 0], px), table[:, 1], py)
    b2 = torch.addcmul(torch.addcmul(table[:, 5], table[:, 3], px), table[:, 4], py)
    b = torch.stack([1.0 - b1 - b2, b1, b2], dim=1).clamp_min(0)
    b = b / b.sum(dim=1, keepdim=True)
    z = table[:, 6:9]
    if perspective:
        w = b / z
        inv_z = w.sum(dim=1)
        bary = w / inv_z[:, None]
        zpix = 1.0 / inv_z
    else:
        bary = b
        zpix = (b * z).sum(dim=1)
    bary_full = torch.zeros((height * width, 3), dtype=torch.float32, device=xy.device)
    depth_full = torch.full((height * width,), math.inf, dtype=torch.float32, device=xy.device)
    bary_full[pix] = bary.float()
    depth_full[pix] = zpix.float()
    return bary_full.reshape(height, width, 3), depth_full.reshape(height, width)


def rasterize(
    xy: torch.Tensor,
    depth: torch.Tensor,
    faces: torch.Tensor,
    width: int,
    height: int,
    perspective: bool = True,
    chunk: int = DEFAULT_CHUNK,
) -> Fragments:
    """Rasterize projected triangles.

    Args:
        xy: (V, 2) pixel coordinates of the vertices (pixel centres at i + 0.5, row 0 at the top).
        depth: (V,) positive view depth of the vertices (used for the depth test and perspective correction).
        faces: (F, 3) int64.
        width, height: image size.
        perspective: perspective-correct barycentrics (False for orthographic / UV-space rasterization).
    """
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise RasterError(f"xy must have shape (V, 2), got {tuple(xy.shape)}")
    if depth.shape != (xy.shape[0],):
        raise RasterError(f"depth must have shape ({xy.shape[0]},), got {tuple(depth.shape)}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise RasterError(f"faces must have shape (F, 3), got {tuple(faces.shape)}")
    faces = faces.to(xy.device)
    face_id = _rasterize_face_ids(xy, depth, faces, width, height, chunk, perspective)
    bary, zbuf = _exact_bary(xy, depth, faces, face_id, width, height, perspective)
    return Fragments(face_id=face_id, bary=bary, depth=zbuf)


def _rasterize_face_ids(xy, depth, faces, width, height, chunk, perspective):
    device = xy.device
    zbuf = torch.full((height * width,), _KEY_EMPTY, dtype=torch.int64, device=device)
    d = depth.double()
    h = -1.0 / d.clamp_min(_NEAR) if perspective else d
    valid = d[faces].min(dim=1).values > _NEAR
    if not bool(valid.any()):
        return torch.full((height, width), -1, dtype=torch.int64, device=device)
    hv = h[faces[valid]]
    hmin, hmax = float(hv.min()), float(hv.max())
    hscale = _DEPTH_LEVELS / max(hmax - hmin, 1e-12)
    for fid, pix, hk in _candidates(xy, faces, width, height, depth, chunk, perspective=perspective):
        q = ((hk - hmin) * hscale).clamp_(0, _DEPTH_LEVELS).long()
        zbuf.scatter_reduce_(0, pix, (q << 32) | fid, reduce="amin", include_self=True)
    face_id = torch.where(zbuf == _KEY_EMPTY, torch.full_like(zbuf, -1), zbuf & 0xFFFFFFFF)
    return face_id.reshape(height, width)


def coverage_count(xy: torch.Tensor, faces: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """(H, W) int32 number of faces whose interior covers each pixel centre (no depth test).

    Used on UV layouts: a texel covered by two faces means overlapping charts.
    """
    counts = torch.zeros(height * width, dtype=torch.int32, device=xy.device)
    for _, pix, _ in _candidates(xy, faces.to(xy.device), width, height, None, strict=True):
        counts.index_add_(0, pix, torch.ones_like(pix, dtype=torch.int32))
    return counts.reshape(height, width)


def face_pixels(xy: torch.Tensor, faces: torch.Tensor, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(N,) face indices and (N,) flat pixel indices of every (face, pixel centre inside it) pair, no depth test
    and centres on an edge left out (as :func:`coverage_count`): which faces cover which texels of a UV layout."""
    found = [(f, pix) for f, pix, _ in _candidates(xy, faces.to(xy.device), width, height, None, strict=True)]
    if not found:
        empty = torch.zeros(0, dtype=torch.int64, device=xy.device)
        return empty, empty
    return torch.cat([f for f, _ in found]).long(), torch.cat([p for _, p in found]).long()


def rasterize_view(vertices: torch.Tensor, faces: torch.Tensor, camera: Camera, width: int,
                   height: int) -> Fragments:
    """Project world-space vertices (V, 3) through ``camera`` and rasterize at (height, width)."""
    xy, depth = camera.project(vertices.double(), width, height)
    return rasterize(xy, depth, faces, width, height, perspective=camera.projection == "perspective")


def interpolate(attributes: torch.Tensor, faces: torch.Tensor, frags: Fragments) -> torch.Tensor:
    """Interpolate per-vertex attributes (V, C) at each pixel -> (H, W, C) float32; zero on background."""
    h, w = frags.face_id.shape
    flat = frags.face_id.reshape(-1)
    pix = (flat >= 0).nonzero().squeeze(1)
    f = faces.to(flat.device).index_select(0, flat[pix])  # (P, 3)
    attr = attributes.to(flat.device).float()
    bary = frags.bary.reshape(-1, 3)[pix]
    vals = sum(attr.index_select(0, f[:, k]) * bary[:, k : k + 1] for k in range(3))
    out = torch.zeros((h * w, attr.shape[1]), dtype=torch.float32, device=flat.device)
    out[pix] = vals
    return out.reshape(h, w, attr.shape[1])
