"""Loading mesh files: format checks, reading with trimesh, repairs, and the notes on what loading changed.

:func:`load_mesh` reads an OBJ (+MTL, textures), PLY, STL, OFF or GLB/glTF file into a :class:`~.mesh.GTexMesh`:
it refuses what it cannot read before trimesh gives a puzzling error (:func:`check_file`; an OBJ past the caps of
:mod:`.obj_objects`), bounds the file's textures (:mod:`.mesh_textures`), drops faces on NaN/infinite vertices,
flattens the scene (:mod:`.scene_flatten`, which caps nodes and placed faces) and decides whether the file's UVs
and texture are kept (one texture per material: as tiles of one atlas, :mod:`.tiles`). What it found and decided
is gathered in a :class:`~.notes.LoadFacts` while it runs; :func:`~.notes.load_notes` words those facts as the
mesh's notes, each logged once here (the validation notes of :func:`~.mesh.mesh_from_arrays` are logged there).
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
import re
import typing
from pathlib import Path

import numpy as np

from .. import LOGGER_NAME
from .. import gltf as gltf_document
from ..errors import GTexError
from ..geometry import GTexMesh, MeshError, check_extent, mesh_from_arrays
from . import obj_objects
from . import scene as scene_flatten
from . import textures as mesh_textures
from . import tiles as texture_tiles
from .files import contained_resolver
from .gltf_file import keep_document, open_gltf
from .notes import LoadFacts, Merge, load_notes

log = logging.getLogger(LOGGER_NAME)

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
#: What a file of each extension starts with (binary formats) or must not start with.
_MAGIC = {".glb": b"glTF"}


def load_mesh(path: str) -> GTexMesh:
    """Load an OBJ (+MTL, textures), PLY, STL, OFF or GLB/glTF file.

    Scenes are flattened with their node transforms applied, one copy per instance; the scene's node tree is kept
    in ``scene`` (the export rebuilds it). UVs and the base-colour texture are kept when the file holds exactly
    one textured geometry, or objects that share one UV space.

    Loading is near-linear in the file's size; what would not be is refused with a message naming the numbers
    (more than :data:`.scene.MAX_SCENE_NODES` nodes, instances placing more than
    :data:`~..geometry.build.MAX_FACES` faces, an OBJ past the caps of :mod:`.obj_objects`) or, for an OBJ's
    objects and groups, read as one object with a note.

    A glTF is checked first for what it asks of its reader (:func:`~..gltf.checks.check_readable`): a required
    extension that is not read, or a primitive that cannot be, is refused naming it; Draco and quantized geometry
    is decoded into plain accessors (:mod:`.gltf_file`), and the export writes it back so.

    Raises:
        MeshError: missing/unreadable file, unsupported extension, no triangles, invalid geometry, past a cap, an
            unread glTF extension or primitive mode; any other failure to read the file, naming the file and the
            cause (no other exception leaves it).
    """
    name, ext = check_file(path)
    try:
        return _load(path, name, ext)
    except GTexError:
        raise
    except Exception as exc:  # the last guard: trimesh and the format code raise many types on odd files
        raise MeshError(f"{name}: could not read the file ({type(exc).__name__}: {exc}). It is damaged or uses a "
                        "part of its format GenesisTex does not read; export it again (e.g. Blender's glTF "
                        "Binary exporter).") from exc


def _load(path: str, name: str, ext: str) -> GTexMesh:
    opened = open_gltf(path, name) if ext in (".glb", ".gltf") else None
    facts = LoadFacts(decoded=opened.note if opened is not None else "")
    obj_text, obj_states = _obj_states(path, name, facts) if ext == ".obj" else (None, None)
    scene = _read_scene(path, name, obj_states is not None, facts, opened.glb if opened is not None else None)
    obj_parts = None
    if obj_text is not None and obj_states is not None:
        obj_parts = obj_objects.match_geometries(scene.geometry, obj_text, states=obj_states)
        facts.split_unmatched = obj_parts is None
    facts.textures = mesh_textures.bound_textures(scene.geometry.values())  # before anything decodes them
    document = None
    if opened is not None:
        kept = keep_document(path, scene, opened)
        document, facts.document_note, facts.tangents = kept.source, kept.why_not, kept.tangents
        facts.document_kept = document is not None
    facts.unread_images = mesh_textures.unread_images(path, ext, scene.geometry.values())
    _drop_nan_faces(scene, name, facts)
    if obj_parts is not None:
        meshes, mesh_part, nodes = scene_flatten.obj_scene_parts(scene, obj_parts, Path(path).stem)
    elif ext == ".obj":  # one object (trimesh splits it by material): no transforms, no scene to keep
        meshes = [g for g in scene.geometry.values() if _has_faces(g)]
        mesh_part, nodes = [0] * len(meshes), []
    else:
        meshes, nodes = scene_flatten.scene_parts(scene, name)
        mesh_part = list(range(len(meshes)))
    if not meshes:
        n_points = sum(len(getattr(g, "vertices", ())) for g in scene.geometry.values())
        raise MeshError(
            f"{name}: the file holds no triangles ({n_points} points/vertices without faces). It is a point "
            "cloud or an empty scene; GenesisTex needs a triangle mesh."
        )
    mesh = _assemble(meshes, mesh_part, nodes, name, facts, _declared_materials(obj_text, document),
                     _part_materials(meshes, document))
    if document is not None:
        # kept so the export writes the painted texture back into the user's own file (skins, animations, names
        # and every other part kept): as it is while the mesh has the file's UVs, re-indexed after an unwrap
        mesh = mesh.replace(source_document=dataclasses.replace(document, uvs=mesh.uvs))
    return mesh


def check_file(path: str) -> tuple[str, str]:
    """(file name, lower-case extension) of a mesh file that exists, can be read and looks like its format.

    Raises:
        MeshError: unsupported extension, missing, unreadable or empty file, bytes that are not its format.
    """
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
    return name, ext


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


def _obj_states(path: str, name: str, facts: LoadFacts) -> tuple[str, dict | None]:
    """An OBJ's text and, when it names several objects or groups that trimesh can split it by in near-linear
    time, its (material, object, group) states (:func:`obj_objects.scan_states`); else None (with
    ``facts.split_too_large`` set when the split was passed over for its size).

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
        facts.split_too_large = why
        return text, None
    return text, states


def _read_scene(path: str, name: str, split: bool, facts: LoadFacts, glb: bytes | None = None):
    """The file as a trimesh Scene, unprocessed; an OBJ split by its objects and groups when ``split``; the GLB
    bytes ``glb`` instead of the file when given (a glTF's decoded equivalent).

    Raises:
        MeshError: trimesh cannot parse the file (naming the files outside the mesh's folder it needed).
    """
    import trimesh

    resolver = contained_resolver(Path(path), facts.refused)
    options: dict[str, typing.Any] = {"split_objects": True, "split_groups": True} if split else {}
    try:
        # process=False: trimesh's processing silently drops faces on NaN/inf vertices (a mesh could turn into
        # "a point cloud"); those are counted and dropped first (_drop_nan_faces), then each geometry is processed.
        if glb is not None:
            return typing.cast(trimesh.Scene, trimesh.load(io.BytesIO(glb), file_type="glb", force="scene",
                                                           process=False))
        return typing.cast(trimesh.Scene, trimesh.load(path, force="scene", process=False, resolver=resolver,
                                                       **options))
    except Exception as exc:  # trimesh raises many types; all mean "cannot parse this file"
        if facts.refused:
            raise MeshError(f"{name}: it needs {', '.join(map(repr, facts.refused))}, outside the mesh's folder, "
                            "which is not read (meshes read only files next to them); copy those files next to the "
                            "mesh and fix the references.") from exc
        raise MeshError(f"could not read mesh file {path}: {type(exc).__name__}: {exc}") from exc


def _has_faces(geom) -> bool:
    import trimesh

    return isinstance(geom, trimesh.Trimesh) and len(geom.faces) > 0


def _drop_nan_faces(scene, name: str, facts: LoadFacts) -> None:
    """Drop the faces on NaN/infinite vertices of every geometry, then process it as trimesh does by default.

    Raises:
        MeshError: every face uses such a vertex, or the coordinates are too large (:func:`~.mesh.check_extent`).
    """
    n_faces = 0
    for geom in scene.geometry.values():
        if _has_faces(geom):
            n_faces += len(geom.faces)
            bad_vertex = ~np.isfinite(np.asarray(geom.vertices)).all(axis=1)
            keep = ~bad_vertex[np.asarray(geom.faces)].any(axis=1)
            check_extent(np.asarray(geom.vertices)[~bad_vertex], name)  # before processing overflows on it
            if not keep.all():
                facts.nan_faces += int((~keep).sum())
                geom.update_faces(keep)
                geom.remove_unreferenced_vertices()
            geom.process()
    if facts.nan_faces and facts.nan_faces == n_faces:
        raise MeshError(f"{name}: all {n_faces} faces use NaN or infinite vertex coordinates; repair the mesh "
                        "(e.g. delete invalid vertices) and export it again.")


def _declared_materials(obj_text: str | None, document: gltf_document.GltfSource | None) -> set[str]:
    """The material names the file itself gives (an OBJ's ``usemtl``, a glTF's materials): trimesh names the
    materials it invents for a file that names none ("material_0"), and those are not the user's."""
    if obj_text is not None:
        return {m.group(1).strip() for m in re.finditer(r"^[ \t]*usemtl[ \t]+(\S[^\r\n]*)", obj_text, re.M)}
    if document is not None:
        return {str(m["name"]) for m in document.document.get("materials") or [] if isinstance(m, dict)
                and isinstance(m.get("name"), str)}
    return set()


def _part_materials(meshes: list, document: gltf_document.GltfSource | None) -> list[int] | None:
    """The glTF material index of each part (-1 for a primitive without one), read through the primitive its
    vertices came from; None without a kept document or origins."""
    if document is None:
        return None
    prims = gltf_document.reindex.primitives(document.document)
    out = []
    for m in meshes:
        origins = scene_flatten.vertex_origins(m)
        if origins is None or not len(origins) or not 0 <= int(origins[0, 0]) < len(prims):
            return None
        material = prims[int(origins[0, 0])].get("material")
        out.append(material if isinstance(material, int) else -1)
    return out


def _assemble(meshes: list, mesh_part: list[int], nodes: list, name: str, facts: LoadFacts,
              declared: set[str], part_materials: list[int] | None = None) -> GTexMesh:
    """One mesh of the flattened parts: the file's UVs and texture kept where the parts share one UV space (or,
    one texture per material, as tiles of one atlas: :mod:`.tiles`), the scene kept when they are several
    objects; the notes logged once."""
    scene = None
    tiled = None
    geometry_count = 1
    partial: tuple[typing.Any, typing.Any, tuple[str, ...], typing.Any] | None = None
    if len(meshes) == 1:
        m = meshes[0]
        verts, faces = m.vertices, m.faces
        normals = scene_flatten.file_normals(m)
        origins = scene_flatten.vertex_origins(m)
        uvs = mesh_textures.visual_uvs(m.visual)
        image = mesh_textures.material_image(m.visual) if uvs is not None else None
    else:
        uvs, image, why_not = mesh_textures.shared_uv_space(meshes)
        if uvs is None and why_not == mesh_textures.DIFFERENT_TEXTURES:
            tiled, tiles_why = texture_tiles.tiled_uv_space(meshes, part_materials)
            if tiled is not None:
                uvs, image = tiled.uvs, tiled.image
            else:
                why_not = tiles_why
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        verts = np.concatenate([m.vertices for m in meshes])
        faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])
        normals = _joined_normals(meshes)
        given = [scene_flatten.vertex_origins(m) for m in meshes]
        tagged = [o for o in given if o is not None]
        origins = np.concatenate(tagged) if len(tagged) == len(given) else None
        n_parts = max(mesh_part) + 1
        shared = len({n.geometry for n in nodes if n.part >= 0}) if n_parts > 1 else 1
        found = texture_tiles.partial_uv_space(meshes) if uvs is None else None
        without: tuple[str, ...] = ()
        if found is not None:  # only some parts have UVs: kept for the UV step, which charts the others
            names = {n.part: n.name for n in nodes if n.part >= 0}
            without = tuple(names.get(mesh_part[k], "") for k in found[2])
            partial = (found[0], found[1], without, found[3])
        facts.merge = Merge(n_parts, shared, uvs is not None, image is not None, why_not, without,
                            tiled.tiles if tiled is not None else ())
        if n_parts == 1:  # one object in several materials (an OBJ): no scene to keep
            geometry_count = 1 if uvs is not None or partial is not None else len(meshes)
        else:
            geometry_count = n_parts
            face_part = np.concatenate([np.full(len(m.faces), k, dtype=np.int64) for k, m in zip(mesh_part, meshes)])
            scene = (tuple(nodes), face_part)
    notes = load_notes(facts)
    for level, text in notes:
        log.log(level, "%s: %s", name, text)
    mesh = mesh_from_arrays(verts, faces, uvs=uvs, texture=image, source=name, geometry_count=geometry_count,
                            notes=tuple(text for _, text in notes), scene=scene, normals=normals,
                            origins=origins, partial_uvs=partial,
                            materials=_material_names(meshes, declared))
    return mesh if tiled is None else mesh.replace(material_tiles=tiled.tiles)


def _material_names(meshes: list, declared: set[str]) -> tuple[list[str], np.ndarray] | None:
    """(the material names, in first use, and the (F,) index of each face's) of the joined parts, or None when
    no part's material has a name the file gives (``declared``; an export then names its one material itself)."""
    names = [str(getattr(getattr(m.visual, "material", None), "name", None) or "") for m in meshes]
    names = [n if n in declared else "" for n in names]
    if not any(names):
        return None
    order = list(dict.fromkeys(n or "material" for n in names))
    index = np.concatenate([np.full(len(m.faces), order.index(n or "material"), dtype=np.int64)
                            for m, n in zip(meshes, names)])
    return order, index


def _joined_normals(meshes: list) -> np.ndarray | None:
    """The parts' file normals, one after another (NaN rows for the parts that gave none), or None when no part
    gave any."""
    given = [scene_flatten.file_normals(m) for m in meshes]
    if all(n is None for n in given):
        return None
    return np.concatenate([np.full((len(m.vertices), 3), np.nan) if n is None else n
                           for m, n in zip(meshes, given)])
