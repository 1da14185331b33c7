"""Load, validate and normalise triangle meshes.

A :class:`GTexMesh` is what every later stage works on: triangles in a normalised render space (bounding-box centre
at the origin, bounding-sphere radius 1, +Y up, front +Z as in glTF), optional per-vertex UVs (v-up, OpenGL/OBJ
convention) and the file's own base-colour texture, plus the transform back to the user's units for export.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import logging
import math
import os
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import LOGGER_NAME, obj_objects
from .errors import GTexError
from .mesh_files import contained_resolver

log = logging.getLogger(LOGGER_NAME)

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
# Rendering works far beyond this; the limit keeps a mistaken multi-million-face scan from exhausting memory.
MAX_FACES = 5_000_000
#: Most nodes a scene (a glTF's node tree) may have: far beyond real assets; a file of more is refused with a message
#: before its tree is walked. An OBJ's objects are capped in obj_objects (MAX_GEOMETRIES and the caps beside it).
MAX_SCENE_NODES = 100_000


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
        return _welded_vertex_normals(self.vertices, self.faces, self.welded_vertex_ids)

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
        """Scene part -> the part whose texels it shares: an instance of a geometry whose faces carry the same UVs
        as an earlier instance (the file's own UVs) shares that one's texels; every other part maps to itself.
        Empty without a scene or UVs."""
        if self.scene is None or self.uvs is None:
            return {}
        corners = {}
        out: dict[int, int] = {}
        first_of: dict[str, int] = {}
        for node in self.scene.nodes:
            if node.part < 0:
                continue
            corners[node.part] = self.uvs[self.faces[self.part_faces[node.part]]]
            primary = first_of.setdefault(node.geometry, node.part)
            a, b = corners[primary], corners[node.part]
            # a mirrored instance (negative determinant) has its winding reversed by the flattening: c, b, a
            same = primary != node.part and a.numel() > 0 and a.shape == b.shape and (
                bool(torch.allclose(a, b, atol=1e-6)) or bool(torch.allclose(a, b.flip(1), atol=1e-6)))
            out[node.part] = primary if same else node.part
        return out

    @functools.cached_property
    def texel_faces(self) -> torch.Tensor:
        """(F',) int64 indices of the faces that own texels in the UV layout: all faces, less those of instances
        that share an earlier instance's texels (:attr:`instance_of`), so each texel has one surface point."""
        shared = [p for p, q in self.instance_of.items() if p != q]
        if not shared:
            return torch.arange(self.num_faces)
        assert self.scene is not None
        return (~torch.isin(self.scene.face_part, torch.tensor(shared))).nonzero().squeeze(1)

    def instance_layers(self) -> list[torch.Tensor]:
        """Face subsets, each giving every texel at most one surface point: :attr:`texel_faces` first, then one
        per further instance (the k-th instance of every geometry whose instances share texels). Work that must
        reach every instance of a shared texel (a mask drawn on any of them) runs once per layer."""
        layers = [self.texel_faces]
        groups: dict[int, list[int]] = {}
        for part, owner in self.instance_of.items():
            if part != owner:
                groups.setdefault(owner, []).append(part)
        for k in range(max((len(g) for g in groups.values()), default=0)):
            faces = torch.cat([self.part_faces[g[k]] for g in groups.values() if len(g) > k]).sort().values
            if faces.numel():
                layers.append(faces)
        return layers

    def require_uvs(self, purpose: str = "this step") -> torch.Tensor:
        """The (V, 2) UVs; raises :class:`MissingUVsError` naming ``purpose`` when the mesh has none."""
        if self.uvs is None:
            raise MissingUVsError(f"{self.source} has no UVs, which {purpose} needs; unwrap it first (uv.unwrap).")
        return self.uvs

    def original_vertices(self) -> torch.Tensor:
        """(V, 3) float64 vertices in the user's units."""
        c = torch.tensor(self.center, dtype=torch.float64)
        return self.vertices.double() / self.scale + c

    def replace(self, **changes) -> GTexMesh:
        """A copy with some fields changed (meshes are immutable: nodes never alter their inputs)."""
        return dataclasses.replace(self, **changes)

    def describe(self) -> str:
        uv = "no UVs" if self.uvs is None else "UVs"
        tex = "" if self.texture is None else f", {self.texture.shape[1]}x{self.texture.shape[0]} texture"
        return f"{self.source}: {self.num_vertices} vertices, {self.num_faces} faces, {uv}{tex}"


def _welded_vertex_normals(vertices: torch.Tensor, faces: torch.Tensor, weld: torch.Tensor) -> torch.Tensor:
    v0, v1, v2 = (vertices[faces[:, k]].double() for k in range(3))
    face_n = torch.cross(v1 - v0, v2 - v0, dim=1)  # length = 2 * area: area weighting for free
    acc = torch.zeros((int(weld.max()) + 1, 3), dtype=torch.float64)
    for k in range(3):
        acc.index_add_(0, weld[faces[:, k]], face_n)
    n = acc[weld]
    length = n.norm(dim=1, keepdim=True)
    n = torch.where(length > 0, n / length.clamp_min(1e-30), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    return n.float()


def _fan_triangulate(faces: np.ndarray) -> np.ndarray:
    k = faces.shape[1]
    tris = [faces[:, [0, j, j + 1]] for j in range(1, k - 1)]
    return np.stack(tris, axis=1).reshape(-1, 3)


def mesh_from_arrays(
    vertices,
    faces,
    uvs=None,
    texture=None,
    source: str = "mesh",
    geometry_count: int = 1,
    notes: tuple[str, ...] = (),
    scene: tuple[tuple[SceneNode, ...], np.ndarray] | None = None,
) -> GTexMesh:
    """Validate raw arrays and build a normalised :class:`GTexMesh`.

    Args:
        vertices: (V, 3) positions in the user's units.
        faces: (F, K) integer indices, K >= 3; polygons are fan-triangulated.
        uvs: optional (V, 2) v-up texture coordinates.
        texture: optional (H, W, 3) image in [0, 1] (array, tensor or PIL image).
        source: name used in messages.
        scene: the source's scene nodes and the (F,) part index of every face in ``faces`` (kept through
            triangulation and the removal of degenerate faces).

    Raises:
        MeshError: no faces, non-finite vertices, indices out of range, too many faces, all faces degenerate.
    """
    note_list = list(notes)
    v = np.asarray(vertices.detach().cpu() if isinstance(vertices, torch.Tensor) else vertices, dtype=np.float64)
    f = np.asarray(faces.detach().cpu() if isinstance(faces, torch.Tensor) else faces)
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
    _check_extent(v, source)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise MeshError(
            f"{source}: face indices must lie in [0, {v.shape[0] - 1}] (the vertex count is {v.shape[0]}), "
            f"found indices from {int(f.min())} to {int(f.max())}. The file is corrupt or faces and vertices "
            "come from different objects."
        )
    face_part = None if scene is None else np.asarray(scene[1], dtype=np.int64)
    if face_part is not None and face_part.shape != (f.shape[0],):
        raise MeshError(f"{source}: {face_part.shape} part indices for {f.shape[0]} faces")
    if f.shape[1] > 3:
        n_poly, k = f.shape
        if face_part is not None:
            face_part = np.repeat(face_part, k - 2)  # fan triangulation keeps each polygon's triangles together
        f = _fan_triangulate(f)
        note_list.append(f"triangulated {n_poly} {k}-sided polygons into {f.shape[0]} triangles")
    if f.shape[0] > MAX_FACES:
        raise MeshError(
            f"{source}: {f.shape[0]} faces is more than the supported {MAX_FACES}. Decimate the mesh "
            "(e.g. Blender's Decimate modifier) to at most that many faces; textures do not need more."
        )
    # Degenerate triangles carry no surface: repeated indices or (numerically) zero area.
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    lo, hi = v.min(axis=0), v.max(axis=0)
    center = (lo + hi) / 2.0
    radius = float(np.sqrt(((v - center) ** 2).sum(axis=1)).max())
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.sqrt((cross**2).sum(axis=1))
    tiny = area2 <= (radius**2) * 1e-14
    degenerate = repeated | tiny
    if degenerate.all():
        raise MeshError(f"{source}: all {f.shape[0]} faces are degenerate (zero area); nothing to texture.")
    if degenerate.any():
        n_bad = int(degenerate.sum())
        f = f[~degenerate]
        if face_part is not None:
            face_part = face_part[~degenerate]
        note_list.append(f"dropped {n_bad} degenerate faces")
        log.info("%s: dropped %d degenerate faces (zero area or repeated vertices)", source, n_bad)

    uv_t = None
    if uvs is not None:
        uv = np.asarray(uvs.detach().cpu() if isinstance(uvs, torch.Tensor) else uvs, dtype=np.float64)
        if uv.shape != (v.shape[0], 2):
            note_list.append(f"ignored UVs of shape {tuple(uv.shape)} (expected ({v.shape[0]}, 2))")
        elif not np.isfinite(uv).all():
            note_list.append("ignored UVs with NaN/inf values")
        else:
            uv_t = torch.from_numpy(uv).float()
    tex_t = None if texture is None else texture_to_tensor(texture)

    scale = 1.0 / radius
    vn = torch.from_numpy((v - center) * scale).float()
    for note in notes:
        log.info("%s: %s", source, note)
    return GTexMesh(
        vertices=vn,
        faces=torch.from_numpy(np.ascontiguousarray(f)),
        uvs=uv_t,
        texture=tex_t,
        center=(float(center[0]), float(center[1]), float(center[2])),
        scale=scale,
        source=source,
        geometry_count=geometry_count,
        notes=tuple(note_list),
        scene=None if scene is None else SceneLayout(tuple(scene[0]), torch.from_numpy(face_part)),
    )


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


def _material_image(visual):
    mat = getattr(visual, "material", None)
    if mat is None:
        return None
    img = getattr(mat, "baseColorTexture", None)
    if img is None:
        img = getattr(mat, "image", None)
    # trimesh invents a 2x2 single-colour image for OBJs without a material (trimesh.visual.material.empty_material);
    # that placeholder is not the file's texture.
    if img is not None and hasattr(img, "size") and max(img.size) <= 2:
        return None
    return img


#: Largest side of a file's texture kept as it is (the largest texture GenesisTex paints); larger ones are
#: downscaled by a whole factor while the image is still compressed in memory or 8-bit, never as float32 (a
#: 445 KB GLB holding a 12000² PNG peaked at 4.4 GB when it was read at full size).
MAX_TEXTURE_SIDE = 8192


def _declared_gltf_images(path: str, ext: str) -> int:
    """How many images a .glb/.gltf file's materials use as base colour (0 for other formats or unreadable JSON)."""
    import json
    import struct

    try:
        if ext == ".glb":
            with open(path, "rb") as fh:
                head = fh.read(20)
                length = struct.unpack("<I", head[12:16])[0]
                doc = json.loads(fh.read(length)) if head[16:20] == b"JSON" else {}
        elif ext == ".gltf":
            with open(path, "rb") as fh:
                doc = json.loads(fh.read())
        else:
            return 0
        if not isinstance(doc, dict):
            return 0
        textures = doc.get("textures") or []
        sources = set()
        for mat in doc.get("materials") or []:
            ref = ((mat or {}).get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
            idx = ref.get("index")
            if isinstance(idx, int) and 0 <= idx < len(textures) and "source" in (textures[idx] or {}):
                sources.add(textures[idx]["source"])
        return len(sources)
    except (OSError, ValueError, TypeError, AttributeError, struct.error):
        return 0


def _bound_material_image(visual, name: str, notes: list) -> None:
    """Downscale the (lazily decoded) PIL image of ``visual``'s material to at most MAX_TEXTURE_SIDE per side,
    with a note; an image that cannot be decoded is left out with a note."""
    mat = getattr(visual, "material", None)
    if mat is None:
        return
    for attr in ("baseColorTexture", "image"):
        img = getattr(mat, attr, None)
        if img is None or not hasattr(img, "size") or not hasattr(img, "reduce"):
            continue
        w, h = img.size
        factor = math.ceil(max(w, h) / MAX_TEXTURE_SIDE)
        if factor <= 1:
            continue
        try:
            if hasattr(img, "draft"):  # JPEG decodes at 1/2, 1/4, 1/8 directly (no full-size pixels)
                img.draft("RGB", (math.ceil(w / factor), math.ceil(h / factor)))
            fw, fh = img.size
            small = img.reduce(max(1, math.ceil(max(fw, fh) / MAX_TEXTURE_SIDE)))
        except Exception as exc:  # PIL raises many types (bombs, truncated data): the texture is left out
            setattr(mat, attr, None)
            notes.append(f"left out the file's {w}x{h} texture: it could not be read ({type(exc).__name__})")
            log.warning("%s: %s", name, notes[-1])
            continue
        setattr(mat, attr, small)
        notes.append(f"downscaled the file's {w}x{h} texture to {small.size[0]}x{small.size[1]} (GenesisTex "
                     f"reads textures up to {MAX_TEXTURE_SIDE} per side)")
        log.warning("%s: %s", name, notes[-1])


#: Largest |coordinate| accepted: squares of 1e154 overflow float64 and a GLB stores float32 (max 3.4e38).
MAX_COORDINATE = 1e30

def _check_extent(v: np.ndarray, source: str) -> None:
    extent = float(np.abs(v).max()) if v.size else 0.0
    if extent > MAX_COORDINATE:
        raise MeshError(
            f"{source}: vertex coordinates reach {extent:.3g}, beyond the {MAX_COORDINATE:.0e} a GLB's 32-bit "
            "floats and the renderer's arithmetic can carry; scale the mesh down (apply its scale in your 3D "
            "tool) and export it again."
        )


#: What a file of each extension starts with (binary formats) or must not start with.
_MAGIC = {".glb": b"glTF"}


def _check_content(path: str, name: str, ext: str) -> None:
    """Refuse a file whose bytes are not its extension's format before trimesh gives a puzzling error."""
    with open(path, "rb") as fh:
        head = fh.read(512)
    if ext in _MAGIC and not head.startswith(_MAGIC[ext]):
        raise MeshError(f"{name}: not a binary glTF file (a .glb starts with 'glTF', this one with {head[:8]!r}); "
                        "the file is damaged or has the wrong extension.")
    if ext in (".obj", ".gltf", ".off") and b"\0" in head:
        raise MeshError(f"{name}: binary content in a text format ({ext}); the file is damaged or has the wrong "
                        "extension.")
    if ext == ".gltf" and not head.lstrip().startswith(b"{"):
        raise MeshError(f"{name}: not a glTF JSON file (it should start with '{{'); use .glb for binary glTF.")


def load_mesh(path: str) -> GTexMesh:
    """Load an OBJ (+MTL, textures), PLY, STL, OFF or GLB/glTF file.

    Scenes are flattened with their node transforms applied, one copy per instance; the scene's node tree is kept
    in ``scene`` (the export rebuilds it). UVs and the base-colour texture are kept when the file holds exactly
    one textured geometry.

    Loading is near-linear in the file's size; what would not be is refused with a message naming the numbers
    (more than MAX_SCENE_NODES nodes, instances placing more than MAX_FACES faces, an OBJ past the caps of
    :mod:`.obj_objects`) or, for an OBJ's objects and groups, read as one object with a note.

    Raises:
        MeshError: missing/unreadable file, unsupported extension, no triangles, invalid geometry, past a cap.
    """
    import trimesh

    name = os.path.basename(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise MeshError(
            f"{name}: unsupported mesh format '{ext or '(none)'}'. Supported: {', '.join(SUPPORTED_EXTENSIONS)}."
        )
    if not os.path.isfile(path):
        raise MeshError(f"mesh file not found: {path}. Put the file in ComfyUI's input folder (or input/3d).")
    if not os.access(path, os.R_OK):
        raise MeshError(f"mesh file is not readable: {path} (check its permissions).")
    if os.path.getsize(path) == 0:
        raise MeshError(f"{name}: the file is empty (0 bytes); it was not written completely. Export it again.")
    _check_content(path, name, ext)
    refused: list[str] = []
    resolver = contained_resolver(Path(path), refused)
    notes: list[str] = []
    obj_text, obj_states = _obj_states(path, name, notes) if ext == ".obj" else (None, None)
    # an OBJ naming several objects/groups is split by them, so each face's object can be told (obj_objects)
    split: dict[str, typing.Any] = {"split_objects": True, "split_groups": True} if obj_states is not None else {}
    try:
        # process=False: trimesh's processing silently drops faces on NaN/inf vertices (a mesh could turn into
        # "a point cloud"); those are counted and dropped here first, then each geometry is processed as usual.
        scene = typing.cast(trimesh.Scene, trimesh.load(path, force="scene", process=False, resolver=resolver,
                                                        **split))
    except Exception as exc:  # trimesh raises many types; all mean "cannot parse this file"
        if refused:
            raise MeshError(f"{name}: it needs {', '.join(map(repr, refused))}, outside the mesh's folder, which is "
                            "not read (meshes read only files next to them); copy those files next to the mesh and "
                            "fix the references.") from exc
        raise MeshError(f"could not read mesh file {path}: {type(exc).__name__}: {exc}") from exc

    obj_parts = None
    if obj_text is not None and obj_states is not None:
        obj_parts = obj_objects.match_geometries(scene.geometry, obj_text, states=obj_states)
    if obj_states is not None and obj_parts is None:
        notes.append("the OBJ's objects and groups could not be told apart; it is kept as one object")
        log.warning("%s: %s", name, notes[-1])
    if refused:
        notes.append(f"did not read {', '.join(map(repr, refused))}: outside the mesh's folder (copy the files "
                     "next to the mesh to use them)")
        log.warning("%s: %s", name, notes[-1])
    for geom in scene.geometry.values():  # before anything decodes the images (dump copies them)
        _bound_material_image(getattr(geom, "visual", None), name, notes)
    declared = _declared_gltf_images(path, ext)
    if declared and not any(_material_image(getattr(g, "visual", None)) is not None for g in scene.geometry.values()):
        # trimesh drops an image PIL refuses to open (decompression-bomb limit, damaged data) without a word
        notes.append(f"the file's base-colour image ({declared} in all) could not be read (damaged, or too large to "
                     "decode): the mesh has no texture of its own")
        log.warning("%s: %s", name, notes[-1])
    n_bad_faces = n_faces = 0
    for geom in scene.geometry.values():
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            n_faces += len(geom.faces)
            bad_vertex = ~np.isfinite(np.asarray(geom.vertices)).all(axis=1)
            keep = ~bad_vertex[np.asarray(geom.faces)].any(axis=1)
            _check_extent(np.asarray(geom.vertices)[~bad_vertex], name)  # before processing overflows on it
            if not keep.all():
                n_bad_faces += int((~keep).sum())
                geom.update_faces(keep)
                geom.remove_unreferenced_vertices()
            geom.process()
    if n_bad_faces:
        if n_bad_faces == n_faces:
            raise MeshError(f"{name}: all {n_faces} faces use NaN or infinite vertex coordinates; repair the mesh "
                            "(e.g. delete invalid vertices) and export it again.")
        notes.append(f"dropped {n_bad_faces} faces on NaN/infinite vertices")
        log.warning("%s: dropped %d of %d faces on NaN/infinite vertices", name, n_bad_faces, n_faces)

    if obj_parts is not None:
        meshes, mesh_part, nodes = _obj_scene_parts(scene, obj_parts, Path(path).stem)
    elif ext == ".obj":  # one object (trimesh splits it by material): no transforms, no scene to keep
        meshes = [g for g in scene.geometry.values() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        mesh_part, nodes = [0] * len(meshes), []
    else:
        meshes, nodes = _scene_parts(scene, name)
        mesh_part = list(range(len(meshes)))
    if not meshes:
        n_points = sum(len(getattr(g, "vertices", ())) for g in scene.geometry.values())
        raise MeshError(
            f"{name}: the file holds no triangles ({n_points} points/vertices without faces). It is a point "
            "cloud or an empty scene; GenesisTex needs a triangle mesh."
        )
    if len(meshes) == 1:
        m = meshes[0]
        uvs = getattr(m.visual, "uv", None) if getattr(m.visual, "kind", None) == "texture" else None
        image = _material_image(m.visual) if uvs is not None else None
        return mesh_from_arrays(m.vertices, m.faces, uvs=uvs, texture=image, source=name, notes=tuple(notes))
    uvs, image, why_not = _shared_uv_space(meshes)
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    verts = np.concatenate([m.vertices for m in meshes])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])
    n_parts = max(mesh_part) + 1
    if n_parts == 1:  # one object in several materials (an OBJ): no scene to keep
        if uvs is None and why_not != NO_UVS:
            notes.append(f"its UVs are not kept ({why_not}); unwrap to get one atlas")
        return mesh_from_arrays(verts, faces, uvs=uvs, texture=image, source=name, notes=tuple(notes),
                                geometry_count=1 if uvs is not None else len(meshes))
    shared = len({n.geometry for n in nodes if n.part >= 0})
    if uvs is not None:
        notes.append(f"kept the scene's {n_parts} objects ({shared} geometries) in the file's own UVs"
                     + (" and its one texture" if image is not None else "") + ", which they share; the export "
                     "gives back the same objects, names and transforms"
                     + (", instances sharing their texels" if shared < n_parts else ""))
    else:
        notes.append(f"merged {n_parts} objects ({shared} geometries) of the scene; their UVs are not kept ({why_not}; "
                     "unwrap to get one atlas); the export gives back the same objects, names and transforms"
                     + (", instances made unique (each gets its own texels)" if shared < n_parts else ""))
    face_part = np.concatenate([np.full(len(m.faces), k, dtype=np.int64) for k, m in zip(mesh_part, meshes)])
    return mesh_from_arrays(verts, faces, uvs=uvs, texture=image, source=name, geometry_count=n_parts,
                            notes=tuple(notes), scene=(tuple(nodes), face_part))


def _obj_states(path: str, name: str, notes: list[str]) -> tuple[str, dict | None]:
    """An OBJ's text and, when it names several objects or groups that trimesh can split it by in near-linear
    time, its (material, object, group) states (:func:`obj_objects.scan_states`); else None, with a note when
    the split was passed over for its size.

    Raises:
        MeshError: a file trimesh cannot read in near-linear time even unsplit (too many materials).
    """
    with open(path, "rb") as fh:
        text = fh.read().decode("utf-8", errors="replace")
    vertices = obj_objects.count_vertices(text)
    why = obj_objects.material_refusal(text, vertices)
    if why is not None:
        raise MeshError(f"{name}: the OBJ uses {why}; merge materials (or split the file) and export it again.")
    if not obj_objects.names_several_parts(text):
        return text, None
    states = obj_objects.scan_states(text)
    why = obj_objects.split_refusal(states, vertices)
    if why is not None:
        notes.append(f"the OBJ's objects and groups are not kept apart ({why}); it is kept as one object")
        log.warning("%s: %s", name, notes[-1])
        return text, None
    return text, states


def _same_image(a, b) -> bool:
    if a is b:
        return True
    if a is None or b is None or getattr(a, "size", None) != getattr(b, "size", None):
        return False
    return a.convert("RGB").tobytes() == b.convert("RGB").tobytes()


NO_UVS = "the file has no UVs"


def _shared_uv_space(meshes) -> tuple[np.ndarray | None, object, str]:
    """The concatenated UVs and the one base-colour image of ``meshes`` when they share one UV space (every part
    has UVs, and all use one image or none), else (None, None, why not)."""
    uvs, images = [], []
    if not any(getattr(m.visual, "kind", None) == "texture" and getattr(m.visual, "uv", None) is not None
               for m in meshes):
        return None, None, NO_UVS
    for m in meshes:
        uv = getattr(m.visual, "uv", None) if getattr(m.visual, "kind", None) == "texture" else None
        if uv is None or len(uv) != len(m.vertices):
            return None, None, "some objects have no UVs"
        uvs.append(np.asarray(uv, dtype=np.float64))
        images.append(_material_image(m.visual))
    first = images[0]
    if any(not _same_image(first, img) for img in images[1:]):
        return None, None, "the objects use different textures, each with its own UV space"
    return np.concatenate(uvs), first, ""


def _matrix(m) -> tuple[float, ...]:
    return tuple(float(x) for x in np.asarray(m, dtype=np.float64).reshape(16))


def _obj_scene_parts(scene, parts, stem: str) -> tuple[list, list[int], list[SceneNode]]:
    """An OBJ's objects and groups as scene nodes: one node per object at the root (named by ``o``), one per group
    beneath its object (or at the root before any ``o``), in the order the file uses them; a node places the faces
    of exactly its (object, group). OBJ has no transforms: every node is the identity."""
    identity = _matrix(np.eye(4))
    keys = list(dict.fromkeys(part for _, part in parts))  # in the order the file first uses them
    names: set[str] = set()

    def unique(base: str) -> str:
        out, k = base, 1
        while out in names:
            out, k = f"{base}.{k}", k + 1
        names.add(out)
        return out

    nodes: list[SceneNode] = []
    object_node: dict = {}
    part_node: dict = {}
    for key in keys:
        if key.obj is not None and key.obj not in object_node:
            object_node[key.obj] = len(nodes)
            nodes.append(SceneNode(unique(key.obj), "", identity, identity))
        if key.obj is not None and key.group is None:  # the object's own faces
            part_node[key] = object_node[key.obj]
        else:  # a group beneath its object, or at the root (faces before any name: the file's stem)
            parent = "" if key.obj is None else nodes[object_node[key.obj]].name
            part_node[key] = len(nodes)
            nodes.append(SceneNode(unique(key.group or stem), parent, identity, identity))
    for k, key in enumerate(keys):
        node = nodes[part_node[key]]
        nodes[part_node[key]] = dataclasses.replace(node, part=k, geometry=node.name)
    index = {key: k for k, key in enumerate(keys)}
    return [scene.geometry[name] for name, _ in parts], [index[part] for _, part in parts], nodes


@dataclass(frozen=True, eq=False)
class _Placed:
    """A geometry placed in world space by one node: what the flattening reads of it (a fraction of the cost of
    copying the trimesh object per instance). The visual is the geometry's own, shared and only read."""

    vertices: np.ndarray
    faces: np.ndarray
    visual: typing.Any


def _place(geom, world: np.ndarray) -> _Placed:
    """``geom`` transformed by ``world`` as trimesh's ``apply_transform`` does it: a transform that mirrors
    reverses the faces' winding, so they keep facing out."""
    from trimesh.transformations import flips_winding, transform_points

    faces = np.asarray(geom.faces)
    if np.abs(world[:3, :3] - np.eye(3)).max() >= 1e-6 and flips_winding(world):
        faces = np.ascontiguousarray(np.fliplr(faces))
    return _Placed(transform_points(geom.vertices, world), faces, geom.visual)


def _scene_parts(scene, source: str = "scene") -> tuple[list, list[SceneNode]]:
    """The scene's triangle meshes in world space (one per node that places a geometry, instances included) and
    every node of its tree, parents first (what the export rebuilds).

    One pass from the root: each node's world transform is its parent's times its own edge, read once from the
    graph (trimesh's ``graph.get`` walks the whole path per node through ``multi_dot``, whose chain ordering is
    cubic in the path: a 100-node chain took 8 s). Refuses, before copying any geometry, a scene whose placed
    instances add up to more than MAX_FACES faces (a small file can place one mesh a million times).

    Raises:
        MeshError: more than MAX_SCENE_NODES nodes, or more than MAX_FACES placed faces.
    """
    import trimesh
    from trimesh.transformations import fix_rigid

    graph = scene.graph
    children = graph.transforms.children
    parents = graph.transforms.parents
    edges = graph.transforms.edge_data
    node_data = graph.transforms.node_data
    repair = graph.repair_rigid
    base = graph.base_frame
    identity = np.eye(4)

    def finish(matrix: np.ndarray) -> np.ndarray:  # what graph.get returns: rigid transforms repaired
        return fix_rigid(matrix, max_deviance=repair) if repair is not None else matrix

    n_nodes = len(node_data) - (base in node_data)
    if n_nodes > MAX_SCENE_NODES:
        raise MeshError(f"{source}: the scene has {n_nodes} nodes, more than the supported {MAX_SCENE_NODES}; "
                        "merge or delete objects (e.g. join meshes in Blender) and export it again.")
    raw_world: dict = {base: identity}
    order: list = []
    queue = collections.deque(children.get(base, []))
    while queue:  # breadth first: parents before children
        node = queue.popleft()
        if node in raw_world:  # a node reached twice (not a tree): the first path wins, as in trimesh's forest
            continue
        parent = parents.get(node, base)
        local = np.asarray(edges.get((parent, node), {}).get("matrix", identity), dtype=np.float64)
        raw_world[node] = raw_world.get(parent, identity) @ local
        order.append((node, parent, local))
        queue.extend(children.get(node, []))
    meshes: list = []
    nodes: list[SceneNode] = []
    placed_faces = 0
    for node, parent, local in order:
        geom_name = node_data.get(node, {}).get("geometry")
        geom = scene.geometry.get(geom_name) if geom_name else None
        world = finish(raw_world[node])
        part = -1
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            placed_faces += len(geom.faces)
            if placed_faces > MAX_FACES:
                raise MeshError(
                    f"{source}: its nodes place more than the supported {MAX_FACES} faces in all (instances "
                    f"counted, {len(meshes) + 1} placed so far); decimate the meshes or use fewer instances.")
            part = len(meshes)
            meshes.append(_place(geom, world))
        nodes.append(SceneNode(str(node), "" if parent == base else str(parent), _matrix(finish(local)),
                               _matrix(world), part, str(geom_name or "") if part >= 0 else ""))
    return meshes, nodes


def _single_item(value, name: str, source: str, count: int | None = None) -> torch.Tensor:
    """Item 0 of a batched (1, ...) core MESH field, trimmed to ``count`` rows (padded batches); refuses B > 1."""
    t = torch.as_tensor(value)
    if t.ndim == (4 if name == "texture" else 3):  # batched; unbatched (V, 3) / (H, W, 3) pass as they are
        if t.shape[0] != 1:
            raise MeshError(
                f"{source}: the MESH holds a batch of {t.shape[0]} meshes ({name} has shape {tuple(t.shape)}); "
                "GenesisTex textures one mesh at a time. Split the batch first."
            )
        t = t[0]
    if count is not None:
        t = t[: int(count)]
    return t


def _batch_count(mesh_obj, name: str):
    counts = getattr(mesh_obj, name, None)
    if counts is None:
        return None
    flat = torch.as_tensor(counts).reshape(-1)
    return int(flat[0]) if flat.numel() else None


def mesh_from_comfy(mesh_obj, source: str = "MESH input") -> GTexMesh:
    """Convert ComfyUI core's MESH with batch size 1.

    Reads ``.vertices`` (B, V, 3) and ``.faces`` (B, F, 3), which every host's MESH has, and, where the host's
    MESH carries them, ``.uvs`` (B, V, 2) in glTF's convention (v = 0 is the image's top row),
    ``.texture`` (B, H, W, 3) and ``.vertex_counts`` / ``.face_counts`` (padded batches). UVs become v-up;
    the texture keeps its rows (row 0 is v = 1 in both conventions). Vertex colours are not a texture: a note
    says they were left out.

    Raises:
        MeshError: not a MESH, a batch of more than one mesh, or invalid geometry (see :func:`mesh_from_arrays`).
    """
    verts = getattr(mesh_obj, "vertices", None)
    faces = getattr(mesh_obj, "faces", None)
    if verts is None or faces is None:
        raise MeshError(
            f"{source}: expected a core MESH with .vertices and .faces, got {type(mesh_obj).__name__}."
        )
    n_verts, n_faces = _batch_count(mesh_obj, "vertex_counts"), _batch_count(mesh_obj, "face_counts")
    v = _single_item(verts, "vertices", source, n_verts)
    f = _single_item(faces, "faces", source, n_faces)
    notes = []
    uvs = getattr(mesh_obj, "uvs", None)
    texture = getattr(mesh_obj, "texture", None)
    uv = None
    if uvs is not None:
        uv = _single_item(uvs, "uvs", source, n_verts).double().clone()
        if uv.ndim == 2 and uv.shape[-1] == 2:
            uv[:, 1] = 1.0 - uv[:, 1]  # glTF v runs down the image; ours runs up
    tex = None
    if texture is not None:
        tex = _single_item(texture, "texture", source)
        if tex.ndim != 3 or tex.shape[-1] not in (3, 4):
            raise MeshError(
                f"{source}: the MESH's texture must have shape (1, H, W, 3) like an IMAGE, got "
                f"{tuple(torch.as_tensor(texture).shape)}."
            )
        if uv is None:
            notes.append("left out the MESH's texture: the MESH has no UVs to place it")
            tex = None
    if getattr(mesh_obj, "vertex_colors", None) is not None:
        notes.append("left out the MESH's vertex colours (GenesisTex paints a texture)")
    return mesh_from_arrays(v, f, uvs=uv, texture=tex, source=source, notes=tuple(notes))


def comfy_mesh_fields(mesh: GTexMesh, texture: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The fields of a core MESH (batch of one) for ``mesh`` in the user's units.

    Returns ``vertices`` (1, V, 3) float32, ``faces`` (1, F, 3) int64 and, when the mesh has UVs, ``uvs``
    (1, V, 2) in glTF's convention (v = 0 at the image's top row) and ``texture`` (1, H, W, 3) float32 in
    [0, 1] (``texture``, else the mesh's own). The inverse of :func:`mesh_from_comfy`.
    """
    out = {
        "vertices": mesh.original_vertices().float().unsqueeze(0).contiguous(),
        "faces": mesh.faces.long().unsqueeze(0).contiguous(),
    }
    if mesh.uvs is not None:
        uv = mesh.uvs.clone().float()
        uv[:, 1] = 1.0 - uv[:, 1]
        out["uvs"] = uv.unsqueeze(0).contiguous()
        tex = texture if texture is not None else mesh.texture
        if tex is not None:
            out["texture"] = texture_to_tensor(tex).unsqueeze(0).contiguous()
    return out
