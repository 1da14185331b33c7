"""Exact pure-torch triangle rasterizer (CPU and CUDA).

Why it is exact (against a float64 ray cast) and fast (~0.03 s per 512² view of a 70k-face scan on 2 cores): each
row of each face's bounding box is cut to exactly the columns whose pixel centres are inside the face (the three
edge functions are affine along a row, so each bounds the columns on one side; solved in float64 relative to the
face's box, so sub-pixel triangles do not crack), which makes every candidate a covered pixel and leaves no
per-pixel inside test; the depth test is one ``scatter_reduce(amin)`` over an int64 key ``quantised depth << 32 |
face id``; barycentrics and depth of each winning face are then recomputed from its box-relative edge functions
and made perspective-correct.

Pixel (i, j) has its centre at (i + 0.5, j + 0.5) in pixel coordinates; row 0 is the top of the image. Triangles
are two-sided (no back-face culling: open meshes show their inside). Triangles with a vertex behind the camera
are skipped (cameras orbit outside the unit sphere, so this never happens for normalised meshes).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import torch

from ..errors import GTexError
from .cameras import Camera

_NEAR = 1e-6
# The final barycentrics' precision: float32 on box-relative coordinates is within ~1e-5 of float64 on sliver
# triangles (1e-6 elsewhere) and 10-25 % faster at 1024²; the output is float32 either way.
_BARY_DTYPE = torch.float32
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
                       depth: torch.Tensor | None, perspective: bool = True, face_depth: torch.Tensor | None = None):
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
    p0, p1, p2 = (xy.index_select(0, faces[:, k]) for k in range(3))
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
    d = face_depth if face_depth is not None else (_face_depths(depth, faces) if depth is not None else None)
    if d is not None:
        ok &= d.min(dim=1).values > _NEAR
    inv = torch.where(ok, 1.0 / torch.where(ok, area, torch.ones_like(area)), torch.zeros_like(area))
    ox, oy = x0 + 0.5 - p0[:, 0], y0 + 0.5 - p0[:, 1]
    a1, bb1, c1 = inv * e2[:, 1], -inv * e2[:, 0], inv * (ox * e2[:, 1] - oy * e2[:, 0])
    a2, bb2, c2 = -inv * e1[:, 1], inv * e1[:, 0], inv * (e1[:, 0] * oy - e1[:, 1] * ox)
    if d is None:
        h = torch.zeros((faces.shape[0], 3), dtype=torch.float64, device=xy.device)
    else:
        h = -1.0 / d.clamp_min(_NEAR) if perspective else d
    dh1, dh2 = h[:, 1] - h[:, 0], h[:, 2] - h[:, 0]
    ah, bh, ch = a1 * dh1 + a2 * dh2, bb1 * dh1 + bb2 * dh2, h[:, 0] + c1 * dh1 + c2 * dh2
    coef = torch.stack([a1, bb1, c1, a2, bb2, c2, ah, bh, ch, x0, y0], dim=1)
    bw = torch.where(ok, x1 - x0 + 1, torch.zeros_like(x0)).long()
    bh_ = torch.where(ok, y1 - y0 + 1, torch.zeros_like(y0)).long()
    return coef, ok, bw, bh_


def _face_depths(depth: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(F, 3) float64 view depth of each face's vertices."""
    return depth.double().index_select(0, faces.reshape(-1)).view(-1, 3)


def _candidates(xy, faces, width, height, depth=None, chunk=DEFAULT_CHUNK, strict=False, perspective=True,
                coefficients=None, depth_shift=0.0, depth_scale=1.0):
    """Yield (face index, pixel index, depth key) of pixel centres inside faces, chunk by chunk; the key is
    ``(h - depth_shift) * depth_scale`` of :func:`_face_coefficients`' h (smaller = nearer).

    ``strict`` excludes centres on an edge (used to count overlaps without counting shared edges twice).
    ``coefficients``: :func:`_face_coefficients`' answer when the caller has it.
    """
    coef_all, ok, bw_all, bh_all = coefficients or _face_coefficients(xy, faces, width, height, depth, perspective)
    idx = ok.nonzero().squeeze(1)
    if idx.numel():
        yield from _span_candidates(coef_all, idx, bw_all, bh_all, width, chunk, strict, depth_shift, depth_scale)


#: How far outside an edge (in barycentric units) a pixel centre still counts as inside when not ``strict``: a
#: centre on an edge shared by two faces is then inside both whatever the rounding (no crack between them).
_EDGE_SLACK = 1e-9
#: How far inside every edge a centre must be when ``strict``.
_STRICT_MARGIN = 1e-6


def _spans(coef: torch.Tensor, bw: torch.Tensor, bh: torch.Tensor, strict: bool):
    """Each row of each face's box, trimmed to exactly the columns whose pixel centres are inside the face: the
    three edge functions ``b = A c + K`` are affine in the column c, so each bounds c on one side, solved in
    float64. ``coef``, ``bw``, ``bh``: :func:`_face_coefficients`' rows of the faces to walk. Returns, per span with
    at least one pixel, its face (row of ``coef``), its row in the box, its first column and its column count."""
    device = coef.device
    face = torch.repeat_interleave(torch.arange(coef.shape[0], device=device), bh)
    first = torch.cumsum(bh, 0) - bh
    row = (torch.arange(face.numel(), device=device) - first.index_select(0, face)).double()
    k = coef[:, :6].index_select(0, face)  # A1, B1, C1, A2, B2, C2
    lo = torch.zeros_like(row)
    hi = bw.index_select(0, face).double() - 1
    margin = _STRICT_MARGIN if strict else -_EDGE_SLACK
    # b1 = A1 c + K1, b2 = A2 c + K2, 1 - b1 - b2 = -(A1 + A2) c + 1 - K1 - K2: each must be >= margin (> strict)
    k1, k2 = torch.addcmul(k[:, 2], k[:, 1], row), torch.addcmul(k[:, 5], k[:, 4], row)
    for a, kk in ((k[:, 0], k1), (k[:, 3], k2), (-(k[:, 0] + k[:, 3]), 1.0 - k1 - k2)):
        flat = a == 0  # the edge is parallel to the row: all of it or none
        bound = (margin - kk) / torch.where(flat, torch.ones_like(a), a)
        if strict:
            lo = torch.where(a > 0, torch.maximum(lo, torch.floor(bound) + 1), lo)
            hi = torch.where(a < 0, torch.minimum(hi, torch.ceil(bound) - 1), hi)
            hi = torch.where(flat & (kk <= margin), torch.full_like(hi, -1.0), hi)
        else:
            lo = torch.where(a > 0, torch.maximum(lo, torch.ceil(bound)), lo)
            hi = torch.where(a < 0, torch.minimum(hi, torch.floor(bound)), hi)
            hi = torch.where(flat & (kk < margin), torch.full_like(hi, -1.0), hi)
    count = (hi - lo + 1).clamp_min(0).long()
    kept = (count > 0).nonzero().squeeze(1)
    return face.index_select(0, kept), row.index_select(0, kept), lo.index_select(0, kept).long(), \
        count.index_select(0, kept)


def _span_candidates(coef_all, idx, bw_all, bh_all, width, chunk, strict, depth_shift, depth_scale):
    """The candidates of faces ``idx``: every pixel of every span (:func:`_spans`), each inside its face; per pixel
    only its index and depth key are computed (a gather per span table and one multiply-add)."""
    device = coef_all.device
    coef = coef_all.index_select(0, idx)
    face, row, col0, count = _spans(coef, bw_all.index_select(0, idx), bh_all.index_select(0, idx), strict)
    k = coef[:, 6:].index_select(0, face)  # Ah, Bh, Ch, x0, y0 of each span's face
    # per span: the depth key at its first column and its step per column, the pixel index of its first column
    # less the span's first candidate number (so a candidate's pixel is its number plus its span's offset)
    ends = torch.cumsum(count, 0)
    starts = ends - count
    depth_table = torch.stack([(k[:, 0] * col0 + k[:, 1] * row + k[:, 2] - depth_shift) * depth_scale,
                               k[:, 0] * depth_scale], dim=1).float()
    pix_offset = (k[:, 4].long() + row.long()) * width + k[:, 3].long() + col0 - starts
    fids = idx.index_select(0, face)
    n_spans = count.numel()
    start = 0
    while start < n_spans:
        offset = int(starts[start])
        stop = max(int(torch.searchsorted(ends, torch.tensor(offset + chunk, device=device), right=True)), start + 1)
        total = int(ends[stop - 1]) - offset
        span = torch.repeat_interleave(torch.arange(start, stop, device=device), count[start:stop])
        number = torch.arange(offset, offset + total, device=device)
        t = depth_table.index_select(0, span)
        col = (number - starts.index_select(0, span)).float()
        yield fids.index_select(0, span), number + pix_offset.index_select(0, span), torch.addcmul(t[:, 0], t[:, 1],
                                                                                                   col)
        start = stop


def _exact_bary(xy, depth, faces, face_id, width, height, perspective, coefficients=None, face_depth=None):
    """Perspective-correct barycentrics and depth of the winning face at each pixel, from its edge functions
    relative to the face's box (float32 is exact to ~1e-7 there: the box offsets are small integers)."""
    rows_cols = (face_id >= 0).nonzero()  # (P, 2): row and column of each covered pixel, no division needed
    pix = rows_cols[:, 0] * width + rows_cols[:, 1]
    fids = face_id.reshape(-1).index_select(0, pix)
    coef = (coefficients or _face_coefficients(xy, faces, width, height, None))[0]
    # one gather per pixel: each face's box-relative edge functions, its box origin and its vertices' depths
    face_depth = face_depth if face_depth is not None else _face_depths(depth, faces)
    table = torch.cat([coef[:, :6], coef[:, 9:11], face_depth], dim=1).to(_BARY_DTYPE)
    table = table.index_select(0, fids)
    px = rows_cols[:, 1].to(_BARY_DTYPE) - table[:, 6]
    py = rows_cols[:, 0].to(_BARY_DTYPE) - table[:, 7]
    b1 = torch.addcmul(torch.addcmul(table[:, 2], table[:, 0], px), table[:, 1], py)
    b2 = torch.addcmul(torch.addcmul(table[:, 5], table[:, 3], px), table[:, 4], py)
    b = torch.stack([1.0 - b1 - b2, b1, b2], dim=1).clamp_min_(0)
    z = table[:, 8:11]
    if perspective:  # with w = b / z: barycentrics w / sum(w), depth sum(b) / sum(w) (b needs no normalising)
        w = b / z
        w_sum = w.sum(dim=1)
        bary = w / w_sum[:, None]
        zpix = b.sum(dim=1) / w_sum
    else:
        bary = b / b.sum(dim=1, keepdim=True)
        zpix = (bary * z).sum(dim=1)
    bary_full = torch.zeros((height * width, 3), dtype=torch.float32, device=xy.device)
    depth_full = torch.full((height * width,), math.inf, dtype=torch.float32, device=xy.device)
    bary_full.index_copy_(0, pix, bary.float())
    depth_full.index_copy_(0, pix, zpix.float())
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
    face_depth = _face_depths(depth, faces)  # gathered once for the coefficients, the depth range and the bary
    coefficients = _face_coefficients(xy, faces, width, height, depth, perspective, face_depth)
    face_id = _rasterize_face_ids(xy, depth, faces, width, height, chunk, perspective, coefficients, face_depth)
    bary, zbuf = _exact_bary(xy, depth, faces, face_id, width, height, perspective, coefficients, face_depth)
    return Fragments(face_id=face_id, bary=bary, depth=zbuf)


def _rasterize_face_ids(xy, depth, faces, width, height, chunk, perspective, coefficients=None, face_depth=None):
    device = xy.device
    zbuf = torch.full((height * width,), _KEY_EMPTY, dtype=torch.int64, device=device)
    d = face_depth if face_depth is not None else _face_depths(depth, faces)
    valid = d.min(dim=1).values > _NEAR
    if not bool(valid.any()):
        return torch.full((height, width), -1, dtype=torch.int64, device=device)
    hv = (-1.0 / d.clamp_min(_NEAR) if perspective else d)[valid]
    hmin, hmax = float(hv.min()), float(hv.max())
    hscale = _DEPTH_LEVELS / max(hmax - hmin, 1e-12)
    for fid, pix, q in _candidates(xy, faces, width, height, depth, chunk, perspective=perspective,
                                   coefficients=coefficients, depth_shift=hmin, depth_scale=hscale):
        zbuf.scatter_reduce_(0, pix, (q.clamp_(0, _DEPTH_LEVELS).long() << 32) | fid, reduce="amin",
                             include_self=True)
    # the face id is the key's low 32 bits; the empty key's are all ones, which read as an int32 are -1
    if sys.byteorder == "little":
        face_id = zbuf.view(torch.int32)[0::2].long()
    else:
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
