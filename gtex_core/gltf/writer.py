"""The painted base colour written back into the user's document, everything else kept.

Every accessor's bytes, every node, name, skin, animation, morph target, camera, light, the other material maps,
extensions and extras come back unchanged. After an unwrap, the painted primitives are first re-indexed to the new
layout (:mod:`.reindex`), and the same write-back follows. A file that gave each material a texture of its own, and
still has its UVs, gets each material's painted image back in its place (one image per UV space, at its own size).

Write-back changes only: the painted materials' ``pbrMetallicRoughness.baseColorTexture`` (now ``texCoord`` 0, the
set that was painted, without a texture transform, which the painting did not apply) and ``baseColorFactor``
(neutral, alpha kept); the image that held the old base colour (or a new image and texture, when the old one is
used elsewhere too); the ``bufferViews``' offsets and lengths around the new image data; ``asset.extras`` gains the
export's provenance keys where the file has none of those names; a triangle primitive without normals gets smooth
ones (a new accessor), since glTF clients shade such a primitive flat.
"""

from __future__ import annotations

import copy
import io
import typing
from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import welded_vertex_normals
from . import maps as gmaps
from . import reindex as gltf_reindex
from . import tangents as gtangents
from .accessors import ARRAY_BUFFER, FLOAT, INDEX_TYPES, AccessorBuffer, AccessorError, accessor_rows
from .document import _TRIANGLES, GltfDocumentError, GltfSource, glb_from


@dataclass(frozen=True)
class WriteBack:
    """GLB bytes of the user's document with the painted texture, and what changed (for the export's info)."""

    glb: bytes
    materials: tuple[str, ...]
    replaced_image: bool
    notes: tuple[str, ...]


def painted_materials(doc: dict) -> list[int | None]:
    """The materials of the triangle primitives (the ones the mesh was read from and painted), in file order;
    None for primitives without a material."""
    out: list[int | None] = []
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            if int(prim.get("mode", _TRIANGLES)) in (4, 5, 6) and "TEXCOORD_0" in (prim.get("attributes") or {}):
                m = prim.get("material")
                if m not in out:
                    out.append(m)
    return out


def _split_unpainted_users(doc: dict, painted: list[int]) -> list[str]:
    """Primitives without UVs that share a painted material get a copy of it as it was (a base-colour texture
    needs TEXCOORD_0: the validator refuses the file otherwise); the notes say which."""
    materials = doc["materials"]
    copies: dict[int, int] = {}
    users: dict[int, int] = {}
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            m = prim.get("material")
            if isinstance(m, int) and m in painted and "TEXCOORD_0" not in (prim.get("attributes") or {}):
                if m not in copies:
                    materials.append(copy.deepcopy(materials[m]))
                    copies[m] = len(materials) - 1
                prim["material"] = copies[m]
                users[m] = users.get(m, 0) + 1
    return [f"material {materials[m].get('name', m)!r} is shared with {n} primitive(s) without UVs: they keep a "
            "copy of it as it was (a texture needs UVs)" for m, n in users.items()]


def _references(doc: dict, kind: str, index: int) -> int:
    """How often ``index`` of ``kind`` ("textures", "images", "bufferViews") is referenced anywhere in the
    document (materials and extensions included): a texture info's ``index``, a texture's ``source``, any
    ``bufferView`` key."""
    key = {"textures": "index", "images": "source", "bufferViews": "bufferView"}[kind]
    count = 0

    def walk(node, parent_key=None) -> None:
        nonlocal count
        if isinstance(node, dict):
            for k, v in node.items():
                if k == key and v == index and isinstance(v, int):
                    if kind != "textures" or parent_key not in ("samplers", "accessors", "images"):
                        count += 1
                else:
                    walk(v, k)
        elif isinstance(node, list):
            for v in node:
                walk(v, parent_key)

    for section, value in doc.items():
        if kind == "textures" and section in ("accessors", "images", "bufferViews", "samplers", "animations",
                                              "skins", "nodes", "scenes"):
            continue  # "index" means a texture only inside materials (and their extensions)
        walk(value, section)
    return count


def _old_alpha(doc: dict, binary: bytes, image: int | None) -> np.ndarray | None:
    """The alpha channel of the file's base-colour image (for materials that use it: MASK or BLEND), or None."""
    if image is None:
        return None
    from PIL import Image

    view = (doc.get("images") or [])[image].get("bufferView")
    if not isinstance(view, int):
        return None
    bv = doc["bufferViews"][view]
    start = int(bv.get("byteOffset", 0))
    try:
        img = Image.open(io.BytesIO(binary[start:start + int(bv["byteLength"])]))
        if "A" not in img.getbands():
            return None
        return np.asarray(img.getchannel("A"))
    except (OSError, ValueError, Image.DecompressionBombError):
        return None


def write_back(source: GltfSource, texture: torch.Tensor, metadata: dict[str, str] | None = None,
               layout: gltf_reindex.NewLayout | None = None,
               tiles: list[tuple[tuple[int, ...], typing.Any]] | None = None,
               maps: dict | None = None) -> WriteBack:
    """The user's document with ``texture`` (T, T, 3) in [0, 1], row 0 at v = 1, as the base colour of every
    painted material, as GLB bytes (see the module docstring for what changes). ``layout``: the texture lies in
    a new UV layout (an unwrap), whose vertices the painted primitives are re-indexed to first
    (:func:`.gltf_reindex.reindex`). ``tiles``: the file gave each material a texture of its own, kept in its
    own UVs: (the material indices, -1 for primitives without one; their (H, W, 3) uint8 image, or a dict of
    "base_colour" and the maps below) per UV space, each written into its materials instead of ``texture``.
    ``maps``: the other material maps laid out like ``texture`` (channel of :data:`.maps.CHANNELS` -> (T, T, 3)),
    written beside the base colour (:mod:`.maps`).

    Raises:
        GltfDocumentError: the document's materials, textures, images or bufferViews do not fit together, or a
            painted material has no tile (the export then rebuilds the file from the mesh).
    """
    try:
        return _write_back(source, texture, metadata, layout, tiles, maps)
    except AccessorError as exc:  # the re-indexing's own, or an accessor it gathers
        raise GltfDocumentError(f"{source.name}: the new UV layout cannot be written into it ({exc})") from None
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise GltfDocumentError(f"{source.name}: its materials, textures or buffers do not fit together "
                                f"({type(exc).__name__}: {exc})") from None


def _write_back(source: GltfSource, texture: torch.Tensor, metadata: dict[str, str] | None,
                layout: gltf_reindex.NewLayout | None,
                tiles: list[tuple[tuple[int, ...], typing.Any]] | None, maps: dict | None) -> WriteBack:
    doc = copy.deepcopy(source.document)
    notes: list[str] = []
    binary = source.binary
    if layout is not None:
        binary, notes = gltf_reindex.reindex(doc, binary, layout)
    materials = doc.setdefault("materials", [])
    found = painted_materials(doc)
    new_material = None
    if None in found:  # primitives without a material get one (glTF's default material shows no texture)
        materials.append({"name": "GenesisTex"})
        new_material = len(materials) - 1
        for mesh in doc.get("meshes") or []:
            for prim in mesh.get("primitives") or []:
                if "material" not in prim and "TEXCOORD_0" in (prim.get("attributes") or {}):
                    prim["material"] = new_material
    painted: list[int] = [k for m in found if isinstance(k := (m if m is not None else new_material), int)]
    notes += _split_unpainted_users(doc, painted)
    groups: list[tuple[list[int], typing.Any]] = [(painted, {"base_colour": texture, **(maps or {})})]
    if tiles is not None:
        groups = [([k for m in members if isinstance(k := (m if m != -1 else new_material), int)],
                   images if isinstance(images, dict) else {"base_colour": images}) for members, images in tiles]
        untiled = set(painted) - {m for members, _ in groups for m in members}
        if untiled:
            raise GltfDocumentError(f"{source.name}: material(s) {sorted(untiled)} were painted but have no tile "
                                    "of the atlas")
        groups = [([m for m in members if m in painted], images) for members, images in groups]
    in_place_all = True
    for members, images in groups:
        if members:
            binary, in_place = _place_image(doc, binary, members, images["base_colour"], notes)
            in_place_all = in_place_all and in_place
            others = {k: v for k, v in images.items() if k != "base_colour" and v is not None}
            if others:
                base = (materials[members[0]].get("pbrMetallicRoughness") or {}).get("baseColorTexture") or {}
                sampler = (doc.get("textures") or [{}])[base["index"]].get("sampler") if "index" in base else None
                binary = gmaps.add_maps(doc, binary, members, others, sampler)
                if "normal" in others:  # the map's frame goes with it (no viewer-generated tangents)
                    binary, tangents = gtangents.add_tangents(doc, binary, set(members))
                    if tangents:
                        notes.append(f"TANGENT written for {tangents} primitive(s): the normal map's frame")
    binary, smoothed = _add_missing_normals(doc, binary)
    if smoothed:
        notes.append(f"{smoothed} primitive(s) had no normals: smooth ones added (viewers would shade them flat)")
    doc["buffers"] = [{**(doc.get("buffers") or [{}])[0], "byteLength": len(binary)}]
    doc["buffers"][0].pop("uri", None)
    if metadata:
        asset = doc.setdefault("asset", {"version": "2.0"})
        extras = asset.setdefault("extras", {})
        if isinstance(extras, dict):
            for key, value in metadata.items():
                extras.setdefault(str(key), str(value))
    names = tuple(str(materials[m].get("name", f"material {m}")) for m in painted)
    return WriteBack(glb_from(doc, binary), names, in_place_all, tuple(dict.fromkeys(notes)))


def _place_image(doc: dict, binary: bytes, members: list[int], image, notes: list[str]) -> tuple[bytes, bool]:
    """``image`` written as the base colour of the materials ``members``: in place of the image their one old
    texture shows when nothing else uses it, else as a new image and texture. Returns the buffer and whether the
    old image was replaced."""
    materials = doc["materials"]
    old_textures = sorted({int(t["index"]) for m in members
                           if isinstance(t := (materials[m].get("pbrMetallicRoughness") or {})
                                         .get("baseColorTexture"), dict) and isinstance(t.get("index"), int)})
    textures = doc.get("textures") or []
    old_image = None
    if len(old_textures) == 1 and old_textures[0] < len(textures):
        old_image = textures[old_textures[0]].get("source")
    blended = any(materials[m].get("alphaMode") in ("MASK", "BLEND") for m in members)
    png = gmaps.png_bytes(image, _old_alpha(doc, binary, old_image) if blended else None)
    views = doc.setdefault("bufferViews", [])
    in_place = (len(old_textures) == 1 and isinstance(old_image, int)
                and not textures[old_textures[0]].get("extensions")
                and _references(doc, "textures", old_textures[0]) == len(
                    [m for m in members if (materials[m].get("pbrMetallicRoughness") or {})
                     .get("baseColorTexture", {}).get("index") == old_textures[0]])
                and _references(doc, "images", old_image) == 1
                and isinstance(doc["images"][old_image].get("bufferView"), int)
                and _references(doc, "bufferViews", doc["images"][old_image]["bufferView"]) == 1)
    if in_place:
        assert isinstance(old_image, int)
        texture_index = old_textures[0]
        entry = doc["images"][old_image]
        entry["mimeType"] = "image/png"
        binary = _relaid(doc, binary, {int(entry["bufferView"]): png})
    else:
        grown = bytearray(binary)
        grown += b"\0" * (-len(grown) % 16)
        views.append({"buffer": 0, "byteOffset": len(grown), "byteLength": len(png)})
        grown += png
        images = doc.setdefault("images", [])
        images.append({"name": "GenesisTex base colour", "bufferView": len(views) - 1, "mimeType": "image/png"})
        new_texture = {"source": len(images) - 1}
        if len(old_textures) == 1 and old_textures[0] < len(textures) and "sampler" in textures[old_textures[0]]:
            new_texture["sampler"] = textures[old_textures[0]]["sampler"]
        textures.append(new_texture)
        doc["textures"] = textures
        texture_index = len(textures) - 1
        binary = bytes(grown)
        if old_textures:
            notes.append("the file's base-colour image is used elsewhere too: kept, the painted one added")
    for m in members:
        pbr = materials[m].setdefault("pbrMetallicRoughness", {})
        old = pbr.get("baseColorTexture") if isinstance(pbr.get("baseColorTexture"), dict) else {}
        info = {"index": texture_index, "texCoord": 0}
        if "extras" in old:
            info["extras"] = old["extras"]
        pbr["baseColorTexture"] = info
        if "baseColorFactor" in pbr:
            factor = pbr["baseColorFactor"]
            alpha = float(factor[3]) if isinstance(factor, list) and len(factor) == 4 else 1.0
            pbr["baseColorFactor"] = [1.0, 1.0, 1.0, alpha]
        if "KHR_materials_pbrSpecularGlossiness" in (materials[m].get("extensions") or {}):
            notes.append(f"material {materials[m].get('name', m)!r} also has a specular-glossiness diffuse "
                         "texture, which viewers supporting that extension show instead")
    return binary, in_place


def _accessor_array(doc: dict, binary: bytes, index: int, dtype, width: int) -> np.ndarray | None:
    """(count, width) of a plain accessor stored as ``dtype`` (no sparse part, tightly packed or strided), or None
    for anything else."""
    try:
        rows = accessor_rows(doc, binary, index)
    except AccessorError:
        return None
    return rows if rows.dtype == np.dtype(dtype) and rows.shape[1] == width else None


def _add_missing_normals(doc: dict, binary: bytes) -> tuple[bytes, int]:
    """Smooth NORMALs (area-weighted, welded by position) appended for the triangle primitives that have none and
    float positions: without them glTF clients must shade flat. Returns the grown buffer and how many got them."""
    buf = AccessorBuffer(doc, binary)
    added = 0
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            attrs = prim.get("attributes") or {}
            if "NORMAL" in attrs or int(prim.get("mode", _TRIANGLES)) != _TRIANGLES or "POSITION" not in attrs:
                continue
            acc = doc["accessors"][attrs["POSITION"]]
            if acc.get("componentType") != FLOAT or acc.get("type") != "VEC3":
                continue  # quantized positions (KHR_mesh_quantization): left as they are
            points = _accessor_array(doc, binary, attrs["POSITION"], np.float32, 3)
            if points is None:
                continue
            if "indices" in prim:
                kind = doc["accessors"][prim["indices"]].get("componentType")
                faces = _accessor_array(doc, binary, prim["indices"], INDEX_TYPES.get(kind, np.uint32), 1)
                if faces is None or kind not in INDEX_TYPES:
                    continue
            else:
                faces = np.arange(len(points))
            faces = faces.reshape(-1, 3).astype(np.int64)
            n = welded_vertex_normals(torch.from_numpy(points.copy()), torch.from_numpy(faces)).numpy()
            attrs["NORMAL"] = buf.add(n, FLOAT, "VEC3", ARRAY_BUFFER)
            added += 1
    return bytes(buf.data), added


def _relaid(doc: dict, binary: bytes, replace: dict[int, bytes]) -> bytes:
    """The buffer laid out anew, bufferView by bufferView in their order, with the bytes of the views in
    ``replace`` swapped (their ``byteLength`` updated); every other view's bytes are copied unchanged at an
    offset congruent to its old one modulo 16, so every accessor keeps its alignment. ``doc``'s views are
    updated in place."""
    out = bytearray()
    for k, view in enumerate(doc.get("bufferViews") or []):
        old_offset = int(view.get("byteOffset", 0))
        data = replace.get(k)
        if data is None:
            data = binary[old_offset:old_offset + int(view["byteLength"])]
        out += b"\0" * ((old_offset - len(out)) % 16)
        if out or old_offset:
            view["byteOffset"] = len(out)
        view["byteLength"] = len(data)
        out += data
    return bytes(out)
