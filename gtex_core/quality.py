"""Weight-free texture quality measures: multi-view consistency, coverage, seams, reconstruction PSNR/SSIM.

They need no network weights, run on the CPU and are what the tests and the ablation table use:

* :func:`reprojection_consistency`: reproject one view's image into another through the mesh and compare colours
  on co-visible pixels (the sampler's decoded views before the merge, or renders of a finished texture).
* :func:`coverage_report`: the share of the surface that is painted, and the unseen areas, each with its size
  and the direction to look at it from.
* :func:`seam_report`: colour jumps across UV chart boundaries (points that are neighbours on the surface but far
  apart in the atlas), against the same measurement across ordinary edges inside charts.
* :func:`psnr`, :func:`ssim`: masked reconstruction quality against a ground truth.

Images are channel-last: views (N, H, W, 3), textures (T, T, 3), masks (..., H, W) bool, values in [0, 1].
"""

from __future__ import annotations

from .errors import GTexError

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from . import render as grender
from .cameras import CameraSet
from .mesh import GTexMesh
from .raster import interpolate, rasterize


class QualityError(GTexError):
    """Inputs a measure cannot use; the message names the input and the expected shape."""


# ----------------------------------------------------------------------------------------------------------------
# Multi-view consistency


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
    fg_eroded = [-F.max_pool2d(-v.mask[None, None].float(), 2 * erode + 1, stride=1, padding=erode)[0, 0] > 0.5
                 for v in views]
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
        grid = torch.stack([gxy[:, 0] / w * 2 - 1, gxy[:, 1] / h * 2 - 1], dim=1).reshape(1, 1, -1, 2)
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


# ----------------------------------------------------------------------------------------------------------------
# Surface structure shared by coverage and seams


def _welded_vertices(mesh: GTexMesh) -> torch.Tensor:
    """(V,) id of each vertex after welding equal positions (UV seams split vertices; the surface does not)."""
    _, weld = torch.unique(mesh.vertices, dim=0, return_inverse=True)
    return weld


def _propagate_labels(faces_ids: torch.Tensor, active: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Connected components of the ``active`` faces linked through shared node ids ``faces_ids`` (F, 3).
    Returns (F,) component labels (the smallest face index of the component; -1 for inactive faces)."""
    f = faces_ids.shape[0]
    big = torch.iinfo(torch.int64).max
    labels = torch.where(active, torch.arange(f), torch.full((f,), big))
    flat = faces_ids.reshape(-1)
    while True:
        node = torch.full((num_nodes,), big, dtype=torch.int64)
        node.scatter_reduce_(0, flat, labels.repeat_interleave(3), reduce="amin")
        new = torch.where(active, node[faces_ids].amin(1), labels)
        if torch.equal(new, labels):
            break
        labels = new
    return torch.where(active, labels, torch.full_like(labels, -1))


def face_areas(mesh: GTexMesh) -> torch.Tensor:
    """(F,) triangle areas in normalised render space."""
    v = mesh.vertices.double()[mesh.faces]
    return torch.linalg.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]).norm(dim=1) / 2


def uv_islands(mesh: GTexMesh) -> torch.Tensor:
    """(F,) UV island (chart) label of each face: faces sharing a vertex (and so its UV) are in one island."""
    return _propagate_labels(mesh.faces, torch.ones(mesh.num_faces, dtype=torch.bool), mesh.num_vertices)


def texel_face_ids(mesh: GTexMesh, size: int) -> torch.Tensor:
    """(T, T) index of the face each texel centre lies in, -1 outside the charts."""
    if mesh.uvs is None:
        raise QualityError(f"{mesh.source} has no UVs; connect it through GTexUVUnwrap first")
    xy = grender.uv_pixel_coords(mesh.uvs, size)
    return rasterize(xy, torch.ones(xy.shape[0], dtype=torch.float64), mesh.faces, size, size,
                     perspective=False).face_id


# ----------------------------------------------------------------------------------------------------------------
# Coverage


@dataclass(frozen=True)
class UnseenArea:
    """A connected unpainted part of the surface.

    Attributes:
        area_fraction: its share of the mesh's surface area.
        faces: number of faces.
        centroid: (x, y, z) area-weighted centre in normalised render space (+Y up, front +Z).
        elevation, azimuth: the camera direction that looks at it head-on (mean outward normal), in the camera
            convention of GTexCameraSet: add a view there to paint it.
    """

    area_fraction: float
    faces: int
    centroid: tuple[float, float, float]
    elevation: float
    azimuth: float

    def describe(self) -> str:
        return (f"{100 * self.area_fraction:.2f} % of the surface ({self.faces} faces) around "
                f"({self.centroid[0]:+.2f}, {self.centroid[1]:+.2f}, {self.centroid[2]:+.2f}), seen from "
                f"elevation {self.elevation:.0f}°, azimuth {self.azimuth:.0f}°")


@dataclass
class CoverageReport:
    """Attributes:
        texel_fraction: painted chart texels / chart texels.
        area_fraction: painted surface area / surface area (faces weighted by their painted texels).
        unseen: connected unseen areas, largest first (faces with less than half their texels painted).
    """

    texel_fraction: float
    area_fraction: float
    unseen: list[UnseenArea]


def direction_angles(direction: torch.Tensor) -> tuple[float, float]:
    """(elevation, azimuth) in degrees of a 3D direction (azimuth 0 = +Z front, 90 = +X)."""
    d = direction.double() / direction.double().norm().clamp_min(1e-12)
    elev = math.degrees(math.asin(float(d[1].clamp(-1, 1))))
    azim = math.degrees(math.atan2(float(d[0]), float(d[2]))) % 360.0
    return elev, azim


def coverage_report(mesh: GTexMesh, coverage: torch.Tensor, min_area_fraction: float = 0.001) -> CoverageReport:
    """Painted share of the surface and the unseen areas from a (T, T) coverage mask (a stage's MASK output).

    Areas smaller than ``min_area_fraction`` of the surface (specks between views) are not listed."""
    if coverage.ndim != 2 or coverage.shape[0] != coverage.shape[1]:
        raise QualityError(f"coverage must be a square (T, T) mask, got {tuple(coverage.shape)}")
    cov = coverage.bool().cpu()
    size = int(cov.shape[0])
    fid = texel_face_ids(mesh, size)
    chart = fid >= 0
    n_chart = int(chart.sum())
    if n_chart == 0:
        raise QualityError(f"{mesh.source}: no texel of the {size}² atlas lies inside a chart")
    texel_fraction = float((cov & chart).sum()) / n_chart
    f = mesh.num_faces
    ids = fid[chart]
    per_face = torch.bincount(ids, minlength=f).double()
    painted = torch.bincount(ids, weights=cov[chart].double(), minlength=f)
    area = face_areas(mesh)
    frac = torch.where(per_face > 0, painted / per_face.clamp_min(1), torch.zeros(f, dtype=torch.float64))
    # Faces too small to own a texel take the coverage of the texel at their UV centroid when it is a chart
    # texel; otherwise the texture cannot show them at all and they are left out.
    valid = per_face > 0
    tiny = ~valid
    if bool(tiny.any()):
        uv_c = mesh.uvs[mesh.faces[tiny]].mean(1)
        px = (uv_c[:, 0] * size).long().clamp(0, size - 1)
        py = ((1 - uv_c[:, 1]) * size).long().clamp(0, size - 1)
        frac[tiny] = cov[py, px].double()
        valid[tiny] = chart[py, px]
    total = float(area[valid].sum())
    area_fraction = float((frac * area)[valid].sum()) / total
    unseen_faces = valid & (frac < 0.5)
    weld = _welded_vertices(mesh)
    labels = _propagate_labels(weld[mesh.faces], unseen_faces, int(weld.max()) + 1)
    areas = []
    fn = torch.linalg.cross(*(mesh.vertices.double()[mesh.faces][:, k] - mesh.vertices.double()[mesh.faces][:, 0]
                              for k in (1, 2)))  # area-weighted normals (length = 2 * area)
    centres = mesh.vertices.double()[mesh.faces].mean(1)
    for lab in torch.unique(labels[labels >= 0]):
        sel = labels == lab
        a = float(area[sel].sum())
        if a / total < min_area_fraction:
            continue
        c = (centres[sel] * area[sel, None]).sum(0) / max(a, 1e-30)
        elev, azim = direction_angles(fn[sel].sum(0) if float(fn[sel].sum(0).norm()) > 1e-9 else c)
        areas.append(UnseenArea(a / total, int(sel.sum()), tuple(float(x) for x in c), elev, azim))
    areas.sort(key=lambda u: -u.area_fraction)
    return CoverageReport(texel_fraction, area_fraction, areas)


def coverage_map(mesh: GTexMesh, coverage: torch.Tensor, texture: torch.Tensor | None = None) -> torch.Tensor:
    """(T, T, 3) picture of a coverage mask: painted texels show the texture (or green), unpainted chart texels
    magenta, texels outside the charts dark grey."""
    size = int(coverage.shape[0])
    chart = texel_face_ids(mesh, size) >= 0
    cov = coverage.bool().cpu() & chart
    painted = texture.float().cpu() if texture is not None else torch.tensor([0.2, 0.75, 0.3]).expand(size, size, 3)
    out = torch.full((size, size, 3), 0.15)
    out = torch.where(cov[..., None], painted, out)
    return torch.where((chart & ~cov)[..., None], torch.tensor([1.0, 0.0, 1.0]).expand(size, size, 3), out)


# ----------------------------------------------------------------------------------------------------------------
# Seams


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


def _edge_pairs(mesh: GTexMesh):
    """Manifold edges as (face a, face b, endpoints in a (E, 2), endpoints in b (E, 2), third vertex of a, of b),
    endpoints as vertex ids in the same welded order on both sides."""
    weld = _welded_vertices(mesh)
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
    """(E,) surface length per UV unit of each face (sqrt of 3D area over UV area)."""
    v = mesh.vertices.double()[mesh.faces[face]]
    t = mesh.uvs.double()[mesh.faces[face]]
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
    if mesh.uvs is None:
        raise QualityError(f"{mesh.source} has no UVs; connect it through GTexUVUnwrap first")
    size = texture.shape[0]
    fa, fb, ca, cb, ta, tb = _edge_pairs(mesh)
    uv = mesh.uvs.double()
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
    """(T, T, 3) picture: the texture darkened, each seam sample drawn on both sides in a heat colour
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


# ----------------------------------------------------------------------------------------------------------------
# Reconstruction


def _pair_check(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None):
    if a.shape != b.shape or a.shape[-1] != 3:
        raise QualityError(f"images must have the same (..., H, W, 3) shape, got {tuple(a.shape)} and "
                           f"{tuple(b.shape)}")
    if mask is not None and tuple(mask.shape) != tuple(a.shape[:-1]):
        raise QualityError(f"mask must have shape {tuple(a.shape[:-1])}, got {tuple(mask.shape)}")


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """PSNR in dB (peak 1) over the masked pixels of (..., H, W, 3) images; inf when identical."""
    _pair_check(a, b, mask)
    d = (a.float() - b.float()) ** 2
    mse = float(d[mask.bool()].mean()) if mask is not None else float(d.mean())
    return float("inf") if mse == 0 else 10 * math.log10(1.0 / mse)


def ssim(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None, window: int = 11) -> float:
    """Mean SSIM (Gaussian window 11, sigma 1.5, K1 0.01, K2 0.03, peak 1) over masked pixels of (H, W, 3) or
    (B, H, W, 3) images. The mask is eroded by the window radius, so windows that straddle its edge (background,
    unpainted texels) do not count."""
    import kornia

    _pair_check(a, b, mask)
    x = (a if a.ndim == 4 else a[None]).permute(0, 3, 1, 2).float()
    y = (b if b.ndim == 4 else b[None]).permute(0, 3, 1, 2).float()
    smap = kornia.metrics.ssim(x, y, window, max_val=1.0, padding="same").mean(1)  # (B, H, W)
    if mask is None:
        return float(smap.mean())
    m = (mask if mask.ndim == 3 else mask[None]).float()[:, None]
    r = window // 2
    inner = (-F.max_pool2d(-m, 2 * r + 1, stride=1, padding=r))[:, 0] > 0.5
    if not bool(inner.any()):
        inner = m[:, 0] > 0.5
    return float(smap[inner].mean())
