"""The mesh data model: :class:`GTexMesh` and the small dataclasses of its parts.

A :class:`GTexMesh` is what every later stage works on: triangles in a normalised render space (bounding-box centre
at the origin, bounding-sphere radius 1, +Y up, front +Z as in glTF), optional per-vertex UVs (v-up, OpenGL/OBJ
convention) and the file's own base-colour texture, plus the transform back to the user's units for export, and
the source's scene tree (:class:`SceneLayout`) when it held several objects. Instances are immutable; valid ones
are built by :func:`.build.mesh_from_arrays`, files are read by :mod:`..loading`, ComfyUI's core MESH is converted
on the node side (``nodes/_core_mesh.py``).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import typing
from dataclasses import dataclass

import torch

from ..errors import GTexError
from ..support.owned_cache import owned_bytes, tensor_bytes
from . import instances as mesh_instances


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


@dataclass(frozen=True)
class MaterialTile:
    """One material's own UV space laid as a tile of the working atlas (a file with one texture per material).

    Attributes:
        rect: (u0, v0, du, dv): the material's UV square [0, 1]^2 lies at [u0, u0 + du] x [v0, v0 + dv] of the
            mesh's UVs (v-up).
        size: (width, height) of the material's image in the file (after loading's bound); the export writes the
            painted image back at this size.
        materials: the glTF material indices that use this UV space and image (-1: primitives without a
            material); () when the file is no glTF.
        name: the material's name, for messages.
    """

    rect: tuple[float, float, float, float]
    size: tuple[int, int]
    materials: tuple[int, ...] = ()
    name: str = ""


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
        shared_texel_layers: the faces of mirrored or stacked charts that share the texels of others, in layers
            (:mod:`..uv.shared_texels`): each is one more surface point for the texels it covers. Set when the UV
            step keeps such a layout; dropped whenever the faces or UVs change.
        material_tiles: where each material's own UV space lies in ``uvs`` when the file gave each material a
            texture of its own (:class:`MaterialTile`), else (); dropped whenever the UVs change.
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
    shared_texel_layers: tuple[torch.Tensor, ...] = ()
    material_tiles: tuple[MaterialTile, ...] = ()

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
        """A copy with some fields changed (meshes are immutable: nodes never alter their inputs). The shared-texel
        layers name faces of one UV layout: new faces or UVs drop them unless given too; the material tiles lie in
        one UV layout: new UVs drop them unless given too."""
        if ("faces" in changes or "uvs" in changes) and "shared_texel_layers" not in changes:
            changes["shared_texel_layers"] = ()
        if "uvs" in changes and "material_tiles" not in changes:
            changes["material_tiles"] = ()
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
