"""The mesh data model: :class:`GTexMesh`, validated and normalised by :func:`mesh_from_arrays`.

A :class:`GTexMesh` is what every later stage works on: triangles in a normalised render space (bounding-box centre
at the origin, bounding-sphere radius 1, +Y up, front +Z as in glTF), optional per-vertex UVs (v-up, OpenGL/OBJ
convention) and the file's own base-colour texture, plus the transform back to the user's units for export, and
the source's scene tree (:class:`SceneLayout`) when it held several objects.

This module is the public face of the mesh modules (listed in the package docstring; ComfyUI's core MESH is
converted on the node side, ``nodes/_core_mesh.py``). It is about 570 lines because the data model (with the small
dataclasses of its parts) and the one function that builds a valid, normalised instance of it
(:func:`mesh_from_arrays`, with its checks of positions, faces, UVs and normals) are one unit.

No import cycle: the loaders import this module, never the other way round. :func:`load_mesh` and
:data:`SUPPORTED_EXTENSIONS` are still importable from here (``gmesh.load_mesh``, ``from .mesh import
load_mesh``): this module's ``__getattr__`` (PEP 562) imports :mod:`.mesh_loading` on their first use, when this
module is complete; the type checker reads them through an ``if TYPE_CHECKING`` import.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import logging
import typing
from dataclasses import dataclass

import numpy as np
import torch

from . import LOGGER_NAME, mesh_instances
from .errors import GTexError
from .owned_cache import owned_bytes, tensor_bytes

if typing.TYPE_CHECKING:  # at run time __getattr__ below resolves them (mesh_loading imports this module)
    from .mesh_loading import SUPPORTED_EXTENSIONS, load_mesh

__all__ = [
    "GTexMesh", "MaterialNames", "PartialUVs", "SceneLayout", "SceneNode", "MeshError", "MissingUVsError", "Repairs",
    "mesh_from_arrays",
    "repair_notes", "texture_to_tensor", "check_extent", "welded_vertex_normals", "MAX_FACES", "MAX_COORDINATE",
    "load_mesh", "SUPPORTED_EXTENSIONS",
]

log = logging.getLogger(LOGGER_NAME)

#: Rendering works far beyond this; the limit keeps a mistaken multi-million-face scan from exhausting memory. It
#: caps the faces of every mesh, and the faces a scene's instances place (scene_flatten reads it when it runs).
MAX_FACES = 5_000_000
#: Largest |coordinate| accepted: squares of 1e154 overflow float64 and a GLB stores float32 (max 3.4e38).
MAX_COORDINATE = 1e30


class MeshError(GTexError):
    """A mesh file or mesh object that cannot be used; the message names the input and the fix."""


class MissingUVsError(MeshError):
    """A mesh without UVs reached a step that needs a UV layout (bake, texture render, export, evaluation)."""


@dataclass(frozen=True)
class SceneNode:
    """One node of the source file's scene tree.

    Attributes:
        name: the node's name in the file.
        parent: its parent's name, or "" at the root.
        local: 16 floats, its transform relative to the parent (row-major 4x4, the file's units).
        world: 16 floats, its transform in the file's world frame.
        part: index of the geometry part it places (faces with that ``face_part``), or -1 (an empty node).
        geometry: the name of the geometry it places in the file ("" for an empty node); two nodes with the same
            name were instances of one geometry.
    """

    name: str
    parent: str
    local: tuple[float, ...]
    world: tuple[float, ...]
    part: int = -1
    geometry: str = ""


@dataclass(frozen=True, eq=False)
class SceneLayout:
    """The scene a multi-object file held, so the export gives back the same objects (names, tree, transforms).

    Attributes:
        nodes: every node, parents before children.
        face_part: (F,) int64, which part (``SceneNode.part``) each face of the flattened mesh belongs to.
    """

    nodes: tuple[SceneNode, ...]
    face_part: torch.Tensor

    @property
    def num_parts(self) -> int:
        return sum(1 for n in self.nodes if n.part >= 0)


@dataclass(frozen=True, eq=False)
class MaterialNames:
    """The file's material of every face, so an export that rebuilds the file names its materials as the file did.

    Attributes:
        names: the materials' names in the order the file first uses them.
        face_material: (F,) int64 index into ``names`` of each face.
    """

    names: tuple[str, ...]
    face_material: torch.Tensor


@dataclass(frozen=True, eq=False)
class PartialUVs:
    """The file's UVs when only some of its parts have them (``GTexMesh.uvs`` is None then: the mesh has no
    layout yet), kept so the UV step can keep that layout and chart only the other parts
    (:func:`.uv.complete_partial_uvs`).

    Attributes:
        uvs: (V, 2) float32 v-up UVs, NaN rows for the vertices of the parts without UVs.
        texture: (H, W, 3) float32 in [0, 1], row 0 is v = 1, the base colour the parts with UVs share, or None.
        missing: the names of the parts without UVs (for the notes; "" where a part has no name).
        colours: (V, 3) float32 in [0, 1], the colour the parts without UVs show (their material's base colour),
            NaN rows for the others, or None; the UV step paints it into their new charts of ``texture``, so a
            workflow that keeps the file's texture keeps their look.
    """

    uvs: torch.Tensor
    texture: torch.Tensor | None = None
    missing: tuple[str, ...] = ()
    colours: torch.Tensor | None = None


@dataclass(frozen=True, eq=False)
class GTexMesh:
    """A validated triangle mesh in normalised render space.

    Attributes:
        vertices: (V, 3) float32, bounding-box centre at the origin, max vertex distance 1.
        faces: (F, 3) int64 vertex indices, no degenerate triangles.
        uvs: (V, 2) float32 per-vertex texture coordinates, v-up, or None.
        texture: (H, W, 3) float32 in [0, 1], row 0 is v = 1, the file's own base colour, or None.
        center: bounding-box centre in the user's units.
        scale: normalised = (original - center) * scale.
        source: where the mesh came from (file name or "MESH input").
        geometry_count: number of geometries the source held (UVs are kept only for one).
        notes: what loading and validation did (triangulated, dropped faces, why UVs were dropped, ...).
        scene: the source's scene tree when it held several objects (:class:`SceneLayout`), else None.
        normals: (V, 3) float32 unit normals the file gave (render space: the normalisation only moves and scales
            uniformly, so directions are the file's world directions), NaN rows for vertices it gave none, or
            None when it gave none at all. Kept through re-indexing (unwraps, splits) with the vertices; the
            export writes :attr:`export_normals`.
        source_document: the glTF document the mesh was read from (:class:`~.gltf_document.GltfSource`), carried
            so the export can write the painted texture back into the user's own file; None for other sources.
        vertex_origins: (V, 2) int64, where each vertex came from in ``source_document`` (its primitive's number
            in document order, its row there; :func:`.gltf_reindex.tag_origins`), or None. Kept through
            re-indexing with the vertices, so the export can write a new UV layout into the file.
        partial_uvs: the file's UVs when only some parts have them (:class:`PartialUVs`), else None.
        materials: the file's material names per face (:class:`MaterialNames`), or None (one material, unnamed).
        unpainted_parts: the names of the file's parts left out of the painting (UV mode ``textured_only``): their
            faces are not in the mesh, and only the write-back into the user's glTF keeps them.
    """

    vertices: torch.Tensor
    faces: torch.Tensor
    uvs: torch.Tensor | None
    texture: torch.Tensor | None
    center: tuple[float, float, float]
    scale: float
    source: str
    geometry_count: int = 1
    notes: tuple[str, ...] = ()
    scene: SceneLayout | None = None
    normals: torch.Tensor | None = None
    source_document: typing.Any = None
    vertex_origins: torch.Tensor | None = None
    partial_uvs: PartialUVs | None = None
    materials: MaterialNames | None = None
    unpainted_parts: tuple[str, ...] = ()

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @functools.cached_property
    def geometry_hash(self) -> str:
        """Hash of the normalised positions and faces (keys the UV-unwrap cache)."""
        h = hashlib.sha256()
        h.update(self.vertices.detach().cpu().contiguous().numpy().tobytes())
        h.update(self.faces.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()

    @functools.cached_property
    def welded_vertex_ids(self) -> torch.Tensor:
        """(V,) int64 id of each vertex's position: vertices split along UV seams share an id."""
        return torch.unique(self.vertices, dim=0, return_inverse=True)[1]

    @functools.cached_property
    def vertex_normals(self) -> torch.Tensor:
        """(V, 3) unit, area-weighted normals, welded by position so UV seams do not split them."""
        return welded_vertex_normals(self.vertices, self.faces, self.welded_vertex_ids)

    @functools.cached_property
    def export_normals(self) -> torch.Tensor:
        """(V, 3) unit normals to export: the file's own where it gave them (hard edges kept), smooth normals of
        the welded surface elsewhere (both copies of a vertex split at a UV seam get one normal)."""
        smooth = self.vertex_normals
        if self.normals is None:
            return smooth
        given = torch.isfinite(self.normals).all(dim=1, keepdim=True)
        return torch.where(given, self.normals, smooth).contiguous()

    @functools.cached_property
    def part_faces(self) -> tuple[torch.Tensor, ...]:
        """Per scene part, the (F_p,) int64 indices of its faces in face order (one sort, not a scan per part);
        () without a scene."""
        if self.scene is None:
            return ()
        part_of = self.scene.face_part
        n = max((node.part for node in self.scene.nodes), default=-1) + 1
        order = torch.argsort(part_of, stable=True)
        counts = torch.bincount(part_of, minlength=n)[:n]
        return tuple(torch.split(order, counts.tolist()))

    @functools.cached_property
    def instance_of(self) -> dict[int, int]:
        """Scene part -> the part whose texels it shares (:func:`.mesh_instances.instance_of`); empty without a
        scene or UVs."""
        return mesh_instances.instance_of(self)

    @functools.cached_property
    def texel_faces(self) -> torch.Tensor:
        """(F',) int64 indices of the faces that own texels in the UV layout (:func:`.mesh_instances.texel_faces`):
        each texel has one surface point."""
        return mesh_instances.texel_faces(self)

    def instance_layers(self) -> list[torch.Tensor]:
        """Face subsets, each giving every texel at most one surface point
        (:func:`.mesh_instances.instance_layers`)."""
        return mesh_instances.instance_layers(self)

    def require_uvs(self, purpose: str = "this step") -> torch.Tensor:
        """The (V, 2) UVs; raises :class:`MissingUVsError` naming ``purpose`` when the mesh has none."""
        if self.uvs is None:
            raise MissingUVsError(f"{self.source} has no UVs, which {purpose} needs; unwrap it first (uv.unwrap).")
        return self.uvs

    def original_vertices(self) -> torch.Tensor:
        """(V, 3) float64 vertices in the user's units."""
        c = torch.tensor(self.center, dtype=torch.float64)
        return self.vertices.double() / self.scale + c

    def get_ram_usage(self) -> int:
        """Bytes this mesh keeps alive: its tensors, the file's binary chunk, and its share of the texel-geometry
        and unwrap caches (their entries go when it goes). ComfyUI v0.3.75's RAM-pressure cache (``--cache-ram``)
        reads it to choose which node results to drop first."""
        binary = getattr(self.source_document, "binary", None)
        held = tensor_bytes(*(getattr(self, f.name) for f in dataclasses.fields(self)))
        return int(held + (len(binary) if isinstance(binary, (bytes, bytearray, memoryview)) else 0)
                   + owned_bytes(self))

    def replace(self, **changes) -> GTexMesh:
        """A copy with some fields changed (meshes are immutable: nodes never alter their inputs)."""
        return dataclasses.replace(self, **changes)

    def describe(self) -> str:
        uv = "no UVs" if self.uvs is None else "UVs"
        tex = "" if self.texture is None else f", {self.texture.shape[1]}x{self.texture.shape[0]} texture"
        return f"{self.source}: {self.num_vertices} vertices, {self.num_faces} faces, {uv}{tex}"


def welded_vertex_normals(vertices: torch.Tensor, faces: torch.Tensor,
                          weld: torch.Tensor | None = None) -> torch.Tensor:
    """(V, 3) float32 unit, area-weighted normals of (V, 3) ``vertices`` and (F, 3) ``faces``, accumulated over the
    vertices of one position (``weld``: (V,) position ids; computed when None), so a UV seam does not split them;
    (0, 0, 1) where no face gives a direction."""
    if weld is None:
        weld = torch.unique(vertices, dim=0, return_inverse=True)[1].reshape(-1)
    v0, v1, v2 = (vertices[faces[:, k]].double() for k in range(3))
    face_n = torch.cross(v1 - v0, v2 - v0, dim=1)  # length = 2 * area: area weighting for free
    acc = torch.zeros((int(weld.max()) + 1, 3), dtype=torch.float64)
    for k in range(3):
        acc.index_add_(0, weld[faces[:, k]], face_n)
    n = acc[weld]
    length = n.norm(dim=1, keepdim=True)
    n = torch.where(length > 0, n / length.clamp_min(1e-30), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    return n.float()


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
        arr = np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0
        return torch.from_numpy(arr.copy())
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


#: The names re-exported from :mod:`.mesh_loading`, resolved when first used (see the module docstring).
_FROM_LOADING = ("load_mesh", "SUPPORTED_EXTENSIONS")

if not typing.TYPE_CHECKING:

    def __getattr__(name: str):
        if name in _FROM_LOADING:
            from . import mesh_loading

            return getattr(mesh_loading, name)
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
