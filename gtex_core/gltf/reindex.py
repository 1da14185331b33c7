"""Write-back after a new UV layout: the user's glTF document with its painted primitives re-indexed to the unwrap.

An unwrap (xatlas) splits vertices along its chart seams, so the painted primitives need new vertex lists; nothing
else in the document has to change. Each vertex of the mesh remembers where it came from in the file (its
*origin*: the primitive's number in document order and its row in that primitive's accessors, tagged at load by
:func:`tag_origins` and carried through every re-indexing like the normals). :func:`reindex` then gives every
painted primitive new accessors gathered through those origins:

- every vertex attribute (POSITION and NORMAL in the file's own local frame and bytes, JOINTS_n / WEIGHTS_n,
  COLOR_n, custom ``_ATTRIBUTES``) and every morph target's deltas follow their vertices;
- TEXCOORD_0 is the new layout; the file's own sets move up one (TEXCOORD_k -> TEXCOORD_k+1) and the material maps
  that read them (normal, occlusion, metallic-roughness, emissive, extension textures) are pointed at their new
  numbers, so they still lie as the file laid them;
- TANGENT is dropped (tangents follow the UVs they were made for; viewers compute new ones), with a note;
- the index list is the unwrap's faces of the primitive; a mesh several nodes place (made unique at load, each
  instance painted in its own texels) gets a re-indexed copy per later instance;
- a primitive whose vertices kept the file's own UVs (a partial layout: only the parts without UVs were charted,
  :func:`~.uv.complete_partial_uvs`) is left as it is.

Nodes, skins (joints, inverse bind matrices), animations, cameras, lights, names, extras and the other
primitives are not touched: they address nodes and accessors, whose numbers stay. The file's old accessors of the
painted primitives are left in place, unused (the validator counts them as information, not as a warning).
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass

import numpy as np

from .accessors import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, INDEX_TYPES, AccessorBuffer, AccessorError, accessor_rows
from .document import _TRIANGLES

#: The vertex attribute trimesh carries the origins in through its own processing (merges, removals).
ORIGIN_ATTRIBUTE = "gtex_origin"


class ReindexError(AccessorError):
    """The document cannot take the new layout (the export then rebuilds the file from the mesh)."""


@dataclass(frozen=True, eq=False)
class NewLayout:
    """The painted mesh as the document needs it.

    Attributes:
        origins: (V, 2) int64 per mesh vertex: its primitive's number (document order) and its row there.
        faces: (F, 3) int64 the mesh's faces.
        uvs: (V, 2) float32 the new UVs, v-up.
        face_part: (F,) int64 the scene part of each face (instances of one primitive are different parts), or
            None for a single part.
        part_names: the name of the node that places each part (:class:`~.mesh.SceneNode`), or ().
    """

    origins: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_part: np.ndarray | None = None
    part_names: tuple[str, ...] = ()


def primitives(doc: dict) -> list[dict]:
    """Every primitive of the document in document order (meshes, then their primitives): the numbering of
    the origins."""
    return [p for mesh in doc.get("meshes") or [] for p in mesh.get("primitives") or []]


def _faces(doc: dict, binary: bytes, prim: dict, count: int) -> np.ndarray:
    if "indices" not in prim:
        return np.arange(count - count % 3, dtype=np.int64).reshape(-1, 3)
    if doc["accessors"][prim["indices"]].get("componentType") not in INDEX_TYPES:
        raise ReindexError("an index accessor is not of an unsigned integer type")
    flat = accessor_rows(doc, binary, prim["indices"]).reshape(-1).astype(np.int64)
    return flat[:len(flat) - len(flat) % 3].reshape(-1, 3)


def _key(vertices: np.ndarray, faces: np.ndarray) -> tuple:
    h = hashlib.sha256(np.ascontiguousarray(vertices, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    return len(vertices), len(faces), h.hexdigest()


def tag_origins(geometries, doc: dict, binary: bytes) -> int:
    """Tag each trimesh geometry read from ``doc`` (before any processing: its vertices and faces are the
    primitive's accessors as they are) with the origin of every vertex (:data:`ORIGIN_ATTRIBUTE`, (V, 2) int64),
    by matching it to its triangle primitive. Returns how many geometries found theirs (the others stay untagged:
    the export then rebuilds the file after an unwrap)."""
    by_key: dict[tuple, list[int]] = {}
    for number, prim in enumerate(primitives(doc)):
        attrs = prim.get("attributes") or {}
        if int(prim.get("mode", _TRIANGLES)) != _TRIANGLES or "POSITION" not in attrs:
            continue
        try:
            points = accessor_rows(doc, binary, attrs["POSITION"])
            by_key.setdefault(_key(points, _faces(doc, binary, prim, len(points))), []).append(number)
        except (AccessorError, KeyError, IndexError, TypeError, ValueError):
            continue
    tagged = 0
    for geom in geometries:
        faces = getattr(geom, "faces", None)
        if faces is None or not len(faces):
            continue
        numbers = by_key.get(_key(np.asarray(geom.vertices), np.asarray(faces)))
        if numbers:  # identical primitives (copies) take their numbers in file order, as trimesh read them
            number = numbers.pop(0)
            n = len(geom.vertices)
            geom.vertex_attributes[ORIGIN_ATTRIBUTE] = np.column_stack(
                [np.full(n, number, dtype=np.int64), np.arange(n, dtype=np.int64)])
            tagged += 1
    return tagged


def _shift_texcoords(material: dict) -> None:
    """Every texture reference of the material but the base colour reads its UV set one number up."""

    def walk(node, key=None) -> None:
        if isinstance(node, dict):
            if isinstance(node.get("index"), int) and key != "baseColorTexture":
                node["texCoord"] = int(node.get("texCoord", 0)) + 1
                transform = (node.get("extensions") or {}).get("KHR_texture_transform")
                if isinstance(transform, dict) and "texCoord" in transform:
                    transform["texCoord"] = int(transform["texCoord"]) + 1
            for k, v in node.items():
                if k != "extras":
                    walk(v, k)
        elif isinstance(node, list):
            for v in node:
                walk(v, key)

    walk(material)


def _renamed(name: str) -> str | None:
    """The attribute's name after the shift of the UV sets; None for the dropped TANGENT."""
    if name == "TANGENT":
        return None
    if name.startswith("TEXCOORD_") and name[9:].isdigit():
        return f"TEXCOORD_{int(name[9:]) + 1}"
    return name


def _reindex_primitive(prim: dict, number: int, mine: np.ndarray, buf: AccessorBuffer, layout: NewLayout) -> int:
    """Give ``prim`` (the file's primitive ``number``, or a copy of it) the vertices and faces of the mesh's faces
    ``mine``. Returns how many TANGENT attributes it dropped."""
    used, local = np.unique(layout.faces[mine], return_inverse=True)
    rows = layout.origins[used, 1]
    attrs = prim.get("attributes") or {}
    count = int(buf.doc["accessors"][attrs["POSITION"]]["count"])
    if rows.max(initial=-1) >= count or rows.min(initial=0) < 0:
        raise ReindexError(f"primitive {number}: rows beyond its {count} vertices")
    new_attrs: dict[str, int] = {}
    dropped = 0
    for name, index in attrs.items():
        renamed = _renamed(name)
        if renamed is None:
            dropped += 1
            continue
        new_attrs[renamed] = buf.gather(index, rows)
    uv = layout.uvs[used].astype(np.float32)
    new_attrs["TEXCOORD_0"] = buf.add(np.column_stack([uv[:, 0], 1.0 - uv[:, 1]]), 5126, "VEC2", ARRAY_BUFFER)
    prim["attributes"] = dict(sorted(new_attrs.items(), key=lambda kv: kv[0] != "POSITION"))
    if prim.get("targets"):
        prim["targets"] = [{_renamed(k) or "": buf.gather(v, rows) for k, v in target.items()
                            if _renamed(k) is not None} for target in prim["targets"]]
    component = 5123 if len(used) < 65535 else 5125
    prim["indices"] = buf.add(local.reshape(-1, 1), component, "SCALAR", ELEMENT_ARRAY_BUFFER)
    prim.pop("mode", None)  # TRIANGLES, the default
    return dropped


def _keeps_its_uvs(doc: dict, binary: bytes, prim: dict, layout: NewLayout, mine: np.ndarray) -> bool:
    """Whether every mesh vertex of the faces ``mine`` (all from ``prim``) has the UV the file gives its row in
    TEXCOORD_0: the primitive kept its own layout, and its data needs no change."""
    attrs = prim.get("attributes") or {}
    if "TEXCOORD_0" not in attrs:
        return False
    used = np.unique(layout.faces[mine])
    try:
        file_uv = accessor_rows(doc, binary, attrs["TEXCOORD_0"])
    except AccessorError:
        return False
    rows = layout.origins[used, 1]
    if file_uv.dtype != np.float32 or rows.max(initial=-1) >= len(file_uv) or rows.min(initial=0) < 0:
        return False  # quantized UVs: re-indexed (their float values are not compared)
    given = file_uv[rows].astype(np.float64)
    mesh_uv = layout.uvs[used].astype(np.float64)
    return bool(np.allclose(given[:, 0], mesh_uv[:, 0], atol=1e-5)
                and np.allclose(given[:, 1], 1.0 - mesh_uv[:, 1], atol=1e-5))


def _instance_node(doc: dict, mesh_index: int, name: str) -> int | None:
    """The node that places ``mesh_index`` under ``name`` (the scene part's node), or None when no single one
    does (unnamed or equally named nodes)."""
    found = [k for k, n in enumerate(doc.get("nodes") or []) if n.get("mesh") == mesh_index and n.get("name") == name]
    return found[0] if len(found) == 1 else None


def reindex(doc: dict, binary: bytes, layout: NewLayout) -> tuple[bytes, list[str]]:
    """Give the primitives the mesh was painted from the new layout (see the module docstring); ``doc`` is
    changed in place. Returns the grown buffer and notes for the export's info.

    A mesh several nodes place (instances) was made unique at load, each instance painted in texels of its own:
    the first instance's node keeps the file's mesh, re-indexed; every other node gets a copy of it re-indexed to
    its own faces (found by the node's name; an instance whose node cannot be told apart shows the first one's
    paint, with a note).

    Raises:
        ReindexError: a painted primitive's data cannot be gathered (sparse or matrix accessors, origins out
            of range), or a material is shared by a painted primitive and one the mesh does not hold (it cannot
            show two layouts).
    """
    prims = primitives(doc)
    originals = copy.deepcopy(prims)  # the file's primitives, for the copies given to later instances
    owner = [m for m, mesh in enumerate(doc.get("meshes") or []) for _ in mesh.get("primitives") or []]
    origins, faces = layout.origins, layout.faces
    if origins.ndim != 2 or origins.shape[1] != 2 or len(origins) != len(layout.uvs):
        raise ReindexError(f"origins of shape {tuple(origins.shape)} for {len(layout.uvs)} vertices")
    face_prim = origins[faces[:, 0], 0]
    face_part = layout.face_part if layout.face_part is not None else np.zeros(len(faces), dtype=np.int64)
    buf = AccessorBuffer(doc, binary)
    painted: set[int] = set()
    dropped_tangents = 0
    extra: dict[int, list[tuple[int, int]]] = {}  # part -> (primitive number, file mesh) of later instances
    kept: set[int] = set()
    for number in np.unique(face_prim).tolist():
        if not 0 <= number < len(prims):
            raise ReindexError(f"a vertex names primitive {number}; the document has {len(prims)}")
        if _keeps_its_uvs(doc, binary, prims[number], layout, face_prim == number):
            kept.add(number)
            continue
        parts = np.unique(face_part[face_prim == number]).tolist()
        mine = (face_prim == number) & (face_part == parts[0])
        # the copies are taken before the first instance is re-indexed: each is re-indexed to its own faces
        for part in parts[1:]:
            extra.setdefault(part, []).append((number, owner[number]))
        dropped_tangents += _reindex_primitive(prims[number], number, mine, buf, layout)
        painted.add(number)
    shared = 0
    for part, found in sorted(extra.items()):
        mesh_index = found[0][1]
        name = layout.part_names[part] if layout.part_names and part < len(layout.part_names) else ""
        node = _instance_node(doc, mesh_index, name)
        if node is None or any(m != mesh_index for _, m in found):
            shared += 1
            continue
        twin = copy.deepcopy(doc["meshes"][mesh_index])
        first = owner.index(mesh_index)
        for number, _ in found:
            mine = (face_prim == number) & (face_part == part)
            prim = twin["primitives"][number - first] = copy.deepcopy(originals[number])
            dropped_tangents += _reindex_primitive(prim, number, mine, buf, layout)
        doc["meshes"].append(twin)
        doc["nodes"][node]["mesh"] = len(doc["meshes"]) - 1
    materials = doc.get("materials") or []
    # the maps of a re-indexed primitive's material read the file's UV sets one number up (a primitive that had
    # none reads none); a primitive not re-indexed cannot share such a material
    shifted: set[int] = {int(m) for n in painted if (m := prims[n].get("material")) is not None
                         and any(a.startswith("TEXCOORD_") for a in originals[n].get("attributes") or {})}
    for number, prim in enumerate(prims):
        if number not in painted and prim.get("material") in shifted and "TEXCOORD_0" in (prim.get("attributes")
                                                                                           or {}):
            raise ReindexError(f"material {prim['material']} is shared with a primitive "
                               + ("that keeps its own UVs" if number in kept else "the mesh does not hold"))
    for m in shifted:
        _shift_texcoords(materials[m])
    notes = []
    if painted:
        notes.append(f"re-indexed {len(painted)} primitive(s) to the new UV layout: attributes, morph targets, "
                     "skins and animations kept; the file's own UV sets moved to TEXCOORD_1 and up")
    if kept:
        notes.append(f"{len(kept)} primitive(s) kept their own UVs, unchanged")
    if extra:
        notes.append(f"{len(extra) - shared} instance(s) of a shared mesh got a copy of it in their own texels"
                     + (f"; {shared} whose node has no name of its own show the first instance's" if shared else ""))
    if dropped_tangents:
        notes.append(f"TANGENT dropped from {dropped_tangents} primitive(s): tangents follow the old UVs "
                     "(viewers compute new ones)")
    return bytes(buf.data), notes
