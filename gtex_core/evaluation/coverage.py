"""Coverage: which share of a mesh's surface a texture painted, and where the unpainted areas are.

A stage's (T, T) coverage mask (the sampler's or the inpainting's MASK output) is mapped onto the surface through
the mesh's UVs: :func:`coverage_report` gives the painted share of the chart texels and of the surface area and
lists the connected unseen areas with their size and the camera direction (elevation, azimuth) that looks at them,
:func:`coverage_map` draws the mask as a picture. The topology helpers the measures share live here too:
:func:`texel_face_ids` (which face each texel lies in), :func:`uv_islands`, :func:`face_areas`. Everything runs on
the CPU without weights; :class:`QualityError` is the error of the surface measures (coverage, seams,
reprojection).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .. import render as grender
from ..errors import GTexError
from ..geometry import GTexMesh


class QualityError(GTexError):
    """Inputs a surface measure cannot use; the message names the input and the expected shape."""


# ----------------------------------------------------------------------------------------------------------------
# Surface structure shared by coverage and seams


def propagate_labels(faces_ids: torch.Tensor, active: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Connected components of the ``active`` (F,) bool faces linked through shared node ids ``faces_ids`` (F, 3).

    Returns (F,) int64 component labels (the smallest face index of the component; -1 for inactive faces)."""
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
    """(F,) float64 triangle areas in normalised render space."""
    v = mesh.vertices.double()[mesh.faces]
    return torch.linalg.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]).norm(dim=1) / 2


def uv_islands(mesh: GTexMesh) -> torch.Tensor:
    """(F,) int64 UV island (chart) label of each face: faces sharing a vertex (and so its UV) are in one island."""
    return propagate_labels(mesh.faces, torch.ones(mesh.num_faces, dtype=torch.bool), mesh.num_vertices)


def texel_face_ids(mesh: GTexMesh, size: int) -> torch.Tensor:
    """(T, T) int64 index of the face each texel centre of a T = ``size`` atlas lies in, -1 outside the charts."""
    mesh.require_uvs("measuring a texture (coverage, seams)")
    return grender.rasterize_uv(mesh, size).face_id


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
            convention of :func:`gtex_core.render.cameras.make_camera_set`: add a view there to paint it.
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
    """(elevation, azimuth) in degrees of a (3,) direction (azimuth 0 = +Z front, 90 = +X)."""
    d = direction.double() / direction.double().norm().clamp_min(1e-12)
    elev = math.degrees(math.asin(float(d[1].clamp(-1, 1))))
    azim = math.degrees(math.atan2(float(d[0]), float(d[2]))) % 360.0
    return elev, azim


def coverage_report(mesh: GTexMesh, coverage: torch.Tensor, min_area_fraction: float = 0.001) -> CoverageReport:
    """Painted share of the surface and the unseen areas from a (T, T) bool coverage mask (a stage's MASK output).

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
        uv_c = mesh.require_uvs("coverage")[mesh.faces[tiny]].mean(1)
        px = (uv_c[:, 0] * size).long().clamp(0, size - 1)
        py = ((1 - uv_c[:, 1]) * size).long().clamp(0, size - 1)
        frac[tiny] = cov[py, px].double()
        valid[tiny] = chart[py, px]
    total = float(area[valid].sum())
    area_fraction = float((frac * area)[valid].sum()) / total
    unseen_faces = valid & (frac < 0.5)
    weld = mesh.welded_vertex_ids
    labels = propagate_labels(weld[mesh.faces], unseen_faces, int(weld.max()) + 1)
    areas = []
    corners = mesh.vertices.double()[mesh.faces]
    fn = torch.linalg.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])  # length = 2 * area
    centres = corners.mean(1)
    for lab in torch.unique(labels[labels >= 0]):
        sel = labels == lab
        a = float(area[sel].sum())
        if a / total < min_area_fraction:
            continue
        c = (centres[sel] * area[sel, None]).sum(0) / max(a, 1e-30)
        elev, azim = direction_angles(fn[sel].sum(0) if float(fn[sel].sum(0).norm()) > 1e-9 else c)
        centre = (float(c[0]), float(c[1]), float(c[2]))
        areas.append(UnseenArea(a / total, int(sel.sum()), centre, elev, azim))
    areas.sort(key=lambda u: -u.area_fraction)
    return CoverageReport(texel_fraction, area_fraction, areas)


def coverage_map(mesh: GTexMesh, coverage: torch.Tensor, texture: torch.Tensor | None = None) -> torch.Tensor:
    """(T, T, 3) picture of a (T, T) coverage mask: painted texels show the (T, T, 3) texture (or green),
    unpainted chart texels magenta, texels outside the charts dark grey."""
    size = int(coverage.shape[0])
    chart = texel_face_ids(mesh, size) >= 0
    cov = coverage.bool().cpu() & chart
    painted = texture.float().cpu() if texture is not None else torch.tensor([0.2, 0.75, 0.3]).expand(size, size, 3)
    out = torch.full((size, size, 3), 0.15)
    out = torch.where(cov[..., None], painted, out)
    return torch.where((chart & ~cov)[..., None], torch.tensor([1.0, 0.0, 1.0]).expand(size, size, 3), out)
