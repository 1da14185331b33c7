"""A valid, normalised :class:`~.mesh.GTexMesh` from arrays: :func:`mesh_from_arrays` and its checks.

Positions (finite, within :data:`MAX_COORDINATE`), faces (triangles; polygons fan-triangulated; degenerate ones
dropped; at most :data:`MAX_FACES`), UVs, normals, vertex origins and partial UV layouts are checked, repaired
where a repair is safe, and the repairs listed as notes the user sees (:class:`Repairs`, :func:`repair_notes`).
"""

from __future__ import annotations

import logging
import typing
from dataclasses import dataclass

import numpy as np
import torch

from .. import LOGGER_NAME
from .mesh import GTexMesh, MaterialNames, MeshError, PartialUVs, SceneLayout, SceneNode

log = logging.getLogger(LOGGER_NAME)

#: Rendering works far beyond this; the limit keeps a mistaken multi-million-face scan from exhausting memory. It
#: caps the faces of every mesh, and the faces a scene's instances place (scene_flatten reads it when it runs).
MAX_FACES = 5_000_000


#: Largest |coordinate| accepted: squares of 1e154 overflow float64 and a GLB stores float32 (max 3.4e38).
MAX_COORDINATE = 1e30


@dataclass
class Repairs:
    """What :func:`mesh_from_arrays` changed while validating (fields in the order their notes come)."""

    #: (polygons, sides, triangles): polygons fan-triangulated, or None
    triangulated: tuple[int, int, int] | None = None
    #: degenerate faces dropped (zero area or repeated vertices)
    degenerate: int = 0
    #: why the UVs given were ignored, "" when they were kept (or none were given)
    ignored_uvs: str = ""
    #: why the normals given were ignored, "" when they were kept (or none were given)
    ignored_normals: str = ""


def repair_notes(repairs: Repairs) -> list[str]:
    """The notes for ``repairs``, in the mesh's wording."""
    out = []
    if repairs.triangulated is not None:
        n_poly, k, n_tri = repairs.triangulated
        out.append(f"triangulated {n_poly} {k}-sided polygons into {n_tri} triangles")
    if repairs.degenerate:
        out.append(f"dropped {repairs.degenerate} degenerate faces")
    if repairs.ignored_uvs:
        out.append(f"ignored UVs {repairs.ignored_uvs}")
    if repairs.ignored_normals:
        out.append(f"ignored the file's normals {repairs.ignored_normals}; the export computes smooth ones")
    return out


def mesh_from_arrays(
    vertices,
    faces,
    uvs=None,
    texture=None,
    source: str = "mesh",
    geometry_count: int = 1,
    notes: tuple[str, ...] = (),
    scene: tuple[tuple[SceneNode, ...], np.ndarray] | None = None,
    normals=None,
    origins=None,
    partial_uvs: tuple[typing.Any, typing.Any, tuple[str, ...], typing.Any] | None = None,
    materials: tuple[typing.Sequence[str], np.ndarray] | None = None,
) -> GTexMesh:
    """Validate raw arrays and build a normalised :class:`GTexMesh`.

    Args:
        vertices: (V, 3) positions in the user's units.
        faces: (F, K) integer indices, K >= 3; polygons are fan-triangulated.
        uvs: optional (V, 2) v-up texture coordinates.
        texture: optional (H, W, 3) image in [0, 1] (array, tensor or PIL image).
        source: name used in messages.
        notes: what the caller did to the input (it logs them itself); the mesh's notes are these, then the ones
            of this validation (:func:`repair_notes`), which are logged here, each once.
        scene: the source's scene nodes and the (F,) part index of every face in ``faces`` (kept through
            triangulation and the removal of degenerate faces).
        normals: optional (V, 3) normals the file gave, in the user's frame (rows of NaN where it gave none);
            made unit length, zero-length rows count as not given.
        origins: optional (V, 2) integer vertex origins in the source glTF (:attr:`GTexMesh.vertex_origins`).
        partial_uvs: optional (uvs (V, 2) with NaN rows, texture or None, names of the parts without UVs, their
            (V, 3) colours or None) when only some parts have UVs and ``uvs`` is None (:class:`PartialUVs`);
            dropped when it does not fit.
        materials: optional (material names, (F,) index of each face's name) (:class:`MaterialNames`), kept
            through triangulation and the removal of degenerate faces like the scene's part indices.

    Raises:
        MeshError: no faces, non-finite vertices, indices out of range, too many faces, all faces degenerate.
    """
    v, f = _checked_arrays(vertices, faces, source)
    face_part = None if scene is None else np.asarray(scene[1], dtype=np.int64)
    if face_part is not None and face_part.shape != (f.shape[0],):
        raise MeshError(f"{source}: {face_part.shape} part indices for {f.shape[0]} faces")
    material_names = () if materials is None else tuple(str(n) for n in materials[0])
    face_material = None if materials is None else np.asarray(materials[1], dtype=np.int64)
    if face_material is not None and (face_material.shape != (f.shape[0],) or (
            len(face_material) and not 0 <= face_material.min() <= face_material.max() < len(material_names))):
        raise MeshError(f"{source}: {face_material.shape} material indices for {f.shape[0]} faces and "
                        f"{len(material_names)} names")
    repairs = Repairs()
    if f.shape[1] > 3:
        n_poly, k = f.shape
        if face_part is not None:
            face_part = np.repeat(face_part, k - 2)  # fan triangulation keeps each polygon's triangles together
        if face_material is not None:
            face_material = np.repeat(face_material, k - 2)
        f = _fan_triangulate(f)
        repairs.triangulated = (n_poly, k, f.shape[0])
    if f.shape[0] > MAX_FACES:
        raise MeshError(
            f"{source}: {f.shape[0]} faces is more than the supported {MAX_FACES}. Decimate the mesh "
            "(e.g. Blender's Decimate modifier) to at most that many faces; textures do not need more."
        )
    lo, hi = v.min(axis=0), v.max(axis=0)
    center = (lo + hi) / 2.0
    radius = float(np.sqrt(((v - center) ** 2).sum(axis=1)).max())
    keep = _non_degenerate(v, f, radius, source)
    if not keep.all():
        repairs.degenerate = int((~keep).sum())
        f = f[keep]
        if face_part is not None:
            face_part = face_part[keep]
        if face_material is not None:
            face_material = face_material[keep]
    uv_t = _checked_uvs(uvs, v.shape[0], repairs)
    normals_t = _checked_normals(normals, v.shape[0], repairs)
    tex_t = None if texture is None else texture_to_tensor(texture)
    own = repair_notes(repairs)
    for note in own:
        log.info("%s: %s", source, note)
    scale = 1.0 / radius
    return GTexMesh(
        vertices=torch.from_numpy((v - center) * scale).float(),
        faces=torch.from_numpy(np.ascontiguousarray(f)),
        uvs=uv_t,
        texture=tex_t,
        center=(float(center[0]), float(center[1]), float(center[2])),
        scale=scale,
        source=source,
        geometry_count=geometry_count,
        notes=tuple(notes) + tuple(own),
        scene=None if scene is None else SceneLayout(tuple(scene[0]), torch.from_numpy(face_part)),
        normals=normals_t,
        vertex_origins=_checked_origins(origins, v.shape[0]),
        partial_uvs=None if uv_t is not None else _checked_partial_uvs(partial_uvs, v.shape[0]),
        materials=None if face_material is None else MaterialNames(
            material_names, torch.from_numpy(np.ascontiguousarray(face_material))),
    )


def _numpy(x) -> np.ndarray:
    return np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x)


def _checked_arrays(vertices, faces, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, K) int64 faces, checked: shapes, integer indices in range, finite and not
    too large coordinates."""
    v = _numpy(vertices).astype(np.float64, copy=False)
    f = _numpy(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{source}: vertices must have shape (V, 3), got {tuple(v.shape)}.")
    if f.size == 0:
        raise MeshError(
            f"{source}: the mesh has no faces ({v.shape[0]} vertices). It is a point cloud or empty; "
            "GenesisTex needs a triangle mesh (export faces from your 3D tool, or mesh the point cloud first)."
        )
    if f.ndim != 2 or f.shape[1] < 3:
        raise MeshError(f"{source}: faces must have shape (F, 3) or (F, K>=3), got {tuple(f.shape)}.")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.equal(np.mod(f, 1), 0)):
            raise MeshError(f"{source}: face indices must be integers, got dtype {f.dtype}.")
    f = f.astype(np.int64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{source}: {int(bad.sum())} of {v.shape[0]} vertices are NaN or infinite (first at index "
            f"{int(np.argmax(bad))}). Repair the mesh (e.g. delete loose/invalid vertices) and export it again."
        )
    check_extent(v, source)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise MeshError(
            f"{source}: face indices must lie in [0, {v.shape[0] - 1}] (the vertex count is {v.shape[0]}), "
            f"found indices from {int(f.min())} to {int(f.max())}. The file is corrupt or faces and vertices "
            "come from different objects."
        )
    return v, f


def _fan_triangulate(faces: np.ndarray) -> np.ndarray:
    k = faces.shape[1]
    tris = [faces[:, [0, j, j + 1]] for j in range(1, k - 1)]
    return np.stack(tris, axis=1).reshape(-1, 3)


def _non_degenerate(v: np.ndarray, f: np.ndarray, radius: float, source: str) -> np.ndarray:
    """(F,) bool: the triangles that carry surface (no repeated index, area above float noise at the mesh's size).

    Raises:
        MeshError: every face is degenerate.
    """
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.sqrt((cross**2).sum(axis=1))
    keep = ~(repeated | (area2 <= (radius**2) * 1e-14))
    if not keep.any():
        raise MeshError(f"{source}: all {f.shape[0]} faces are degenerate (zero area); nothing to texture.")
    return keep


def _checked_uvs(uvs, n_vertices: int, repairs: Repairs) -> torch.Tensor | None:
    """(V, 2) float32 UVs, or None (none given, or ignored: ``repairs.ignored_uvs`` says why)."""
    if uvs is None:
        return None
    uv = _numpy(uvs).astype(np.float64)
    if uv.shape != (n_vertices, 2):
        repairs.ignored_uvs = f"of shape {tuple(uv.shape)} (expected ({n_vertices}, 2))"
        return None
    if not np.isfinite(uv).all():
        repairs.ignored_uvs = "with NaN/inf values"
        return None
    return torch.from_numpy(uv).float()


def _checked_normals(normals, n_vertices: int, repairs: Repairs) -> torch.Tensor | None:
    """(V, 3) float32 unit normals with NaN rows where none was given (or its length was 0), or None (none given,
    or ignored: ``repairs.ignored_normals`` says why)."""
    if normals is None:
        return None
    n = _numpy(normals).astype(np.float64)
    if n.shape != (n_vertices, 3):
        repairs.ignored_normals = f"of shape {tuple(n.shape)} (expected ({n_vertices}, 3))"
        return None
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.sqrt((n**2).sum(axis=1, keepdims=True))
        ok = np.isfinite(length) & (length > 1e-12)
        unit = np.where(ok, n / np.where(ok, length, 1.0), np.nan)
    if not ok.any():
        return None
    return torch.from_numpy(unit).float()


def _checked_origins(origins, n_vertices: int) -> torch.Tensor | None:
    """(V, 2) int64 vertex origins, or None when none were given or they do not fit the vertices."""
    if origins is None:
        return None
    o = _numpy(origins)
    if o.shape != (n_vertices, 2) or o.dtype.kind not in "iu":
        return None
    return torch.from_numpy(o.astype(np.int64))


def _checked_partial_uvs(partial, n_vertices: int) -> PartialUVs | None:
    """:class:`PartialUVs` of (uvs, texture, missing names, colours), or None when none were given, they do not fit
    the vertices, or no vertex (or every vertex) has UVs."""
    if partial is None:
        return None
    uvs, texture, missing, colours = partial
    uv = _numpy(uvs).astype(np.float64)
    if uv.shape != (n_vertices, 2):
        return None
    given = np.isfinite(uv).all(axis=1)
    if given.all() or not given.any():
        return None
    uv[~given] = np.nan
    rgb = None if colours is None else _numpy(colours).astype(np.float64)
    if rgb is not None and rgb.shape != (n_vertices, 3):
        rgb = None
    return PartialUVs(torch.from_numpy(uv).float(), None if texture is None else texture_to_tensor(texture),
                      tuple(str(name) for name in missing), None if rgb is None else torch.from_numpy(rgb).float())


def texture_to_tensor(image) -> torch.Tensor:
    """(H, W, 3) float32 in [0, 1] from a PIL image (any mode, palette included), array or tensor."""
    if isinstance(image, torch.Tensor):
        t = image.detach().cpu().float()
        if t.ndim == 4 and t.shape[0] == 1:
            t = t[0]
        if t.ndim != 3 or t.shape[-1] not in (3, 4):
            raise MeshError(f"texture must have shape (H, W, 3), got {tuple(t.shape)}")
        return t[..., :3].clamp(0, 1).contiguous()
    if hasattr(image, "convert"):
        # 8-bit first, then one float32 copy scaled in place (a float64 or second float32 temporary would
        # double the peak of a large texture)
        rgb = torch.from_numpy(np.array(image.convert("RGB"), dtype=np.uint8, copy=True))
        return rgb.to(torch.float32).div_(255.0)
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[-1] not in (3, 4):
        raise MeshError(f"texture must have shape (H, W, 3), got {tuple(arr.shape)}")
    arr = arr[..., :3].astype(np.float32)
    if arr.max() > 1.0:
        arr = arr / 255.0
    return torch.from_numpy(arr.copy())


def check_extent(v: np.ndarray, source: str) -> None:
    """Refuse (V, 3) coordinates beyond :data:`MAX_COORDINATE` (what a GLB and the renderer can carry).

    Raises:
        MeshError: naming the largest coordinate and the fix.
    """
    extent = float(np.abs(v).max()) if v.size else 0.0
    if extent > MAX_COORDINATE:
        raise MeshError(
            f"{source}: vertex coordinates reach {extent:.3g}, beyond the {MAX_COORDINATE:.0e} a GLB's 32-bit "
            "floats and the renderer's arithmetic can carry; scale the mesh down (apply its scale in your 3D "
            "tool) and export it again."
        )
