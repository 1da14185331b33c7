"""Compressed and quantized geometry decoded into plain accessors, before anything reads the document.

Users' files come Draco-compressed (``KHR_draco_mesh_compression``: Blender's "Compression", most web pipelines) or
quantized (``KHR_mesh_quantization``, and normalized integer UVs, which core glTF allows: ``gltf-transform
quantize``). trimesh reads neither as the file means it (placeholder zeros for Draco, raw integers for UVs), so
:func:`decode` turns the document into its plain equivalent first: each Draco primitive's attributes and indices
decoded (DracoPy) into the accessors the primitive names, each integer POSITION/NORMAL/TANGENT/TEXCOORD accessor
(morph targets too) rewritten as float32 of the values it stands for, and the extensions no longer used dropped.
trimesh, the UV checks and the write-back then all read the same plain document, so the file comes back with
every part kept, written uncompressed (the note says so, and how to compress it again).
"""

from __future__ import annotations

import copy
import importlib.util
import re
from dataclasses import dataclass

import numpy as np

from . import meshopt
from .accessors import COMPONENT_TYPES, ELEMENT_ARRAY_BUFFER, FLOAT, AccessorBuffer, AccessorError, accessor_rows
from .document import GltfDocumentError, GltfSource

DRACO = "KHR_draco_mesh_compression"
QUANTIZATION = "KHR_mesh_quantization"
MESHOPT = "EXT_meshopt_compression"
_STRIP, _FAN = 5, 6
#: The attributes KHR_mesh_quantization lets a file store as integers (JOINTS, WEIGHTS, COLOR are integers in
#: core glTF and read as such).
_FLOAT_ATTRIBUTE = re.compile(r"^(POSITION|NORMAL|TANGENT|TEXCOORD_\d+)$")
#: The largest value of each signed/unsigned integer component type: a normalized value is c / max (at least -1).
_NORMALIZED_MAX = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0, 5125: 4294967295.0}
_DTYPE_COMPONENT = {np.dtype(v): k for k, v in COMPONENT_TYPES.items()}


def draco_available() -> bool:
    """Whether DracoPy (the Draco decoder, a requirement) can be imported."""
    return importlib.util.find_spec("DracoPy") is not None


@dataclass(frozen=True)
class Decoded:
    """What :func:`decode` changed.

    Attributes:
        draco_primitives: primitives decoded from Draco.
        dequantized: integer vertex accessors rewritten as float32.
        dropped: the extensions removed from the document (nothing uses them any more).
        meshopt_views: bufferViews decoded from meshopt.
        strips_and_fans: triangle strip and fan primitives given triangle lists.
    """

    draco_primitives: int = 0
    dequantized: int = 0
    dropped: tuple[str, ...] = ()
    meshopt_views: int = 0
    strips_and_fans: int = 0

    def note(self, before: int, after: int) -> str:
        """The load note: what was decoded, and that the export writes it back plain (``before``/``after``: the
        document's binary bytes)."""
        parts = []
        if self.meshopt_views:
            parts.append(f"meshopt-compressed data ({self.meshopt_views} bufferView(s))")
        if self.draco_primitives:
            parts.append(f"Draco-compressed geometry ({self.draco_primitives} primitive(s))")
        if self.dequantized:
            parts.append(f"quantized attributes ({self.dequantized} accessor(s))")
        if self.strips_and_fans:
            parts.append(f"triangle strips or fans ({self.strips_and_fans} primitive(s), as triangle lists)")
        if MESHOPT in self.dropped:  # gltf-transform's meshopt quantizes too
            again = "`gltf-transform meshopt`"
        else:
            again = " and ".join(cmd for ext, cmd in ((DRACO, "`gltf-transform draco`"),
                                                       (QUANTIZATION, "`gltf-transform quantize`"))
                                 if ext in self.dropped or (ext == QUANTIZATION and self.dequantized))
        packed = self.meshopt_views or self.draco_primitives or self.dequantized
        return (f"decoded its {' and '.join(parts)}: the export writes the file back with plain accessors"
                + (", uncompressed" if packed else "") + f" ({_size(before)} of data become {_size(after)}"
                + (f"; {again} compresses it again)" if again else ")"))


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MB" if n >= 2**20 else f"{max(n / 1024, 0.1):.1f} KB"


def _vertex_accessors(doc: dict) -> list[int]:
    """The accessors the primitives (and their morph targets) use for POSITION/NORMAL/TANGENT/TEXCOORD_n."""
    found: dict[int, None] = {}
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            for attrs in [prim.get("attributes") or {}, *(prim.get("targets") or [])]:
                for name, index in attrs.items():
                    if _FLOAT_ATTRIBUTE.match(str(name)) and isinstance(index, int):
                        found[index] = None
    return list(found)


def _quantized(doc: dict) -> list[int]:
    accessors = doc.get("accessors") or []
    return [k for k in _vertex_accessors(doc)
            if 0 <= k < len(accessors) and accessors[k].get("componentType", FLOAT) != FLOAT]


def _draco_primitives(doc: dict) -> list[dict]:
    return [p for mesh in doc.get("meshes") or [] for p in mesh.get("primitives") or []
            if DRACO in (p.get("extensions") or {})]


def _meshopt_views(doc: dict) -> list[dict]:
    return [v for v in doc.get("bufferViews") or [] if isinstance(v, dict) and MESHOPT in (v.get("extensions") or {})]


def _strips_and_fans(doc: dict) -> list[dict]:
    return [p for mesh in doc.get("meshes") or [] for p in mesh.get("primitives") or []
            if p.get("mode") in (_STRIP, _FAN)]


def needs_decoding(doc: dict) -> bool:
    """Whether ``doc`` has meshopt bufferViews, Draco primitives, integer vertex attributes or triangle strips or
    fans that :func:`decode` makes plain."""
    return bool(_meshopt_views(doc) or _draco_primitives(doc) or _quantized(doc) or _strips_and_fans(doc))


def triangle_list(order: np.ndarray, mode: int) -> np.ndarray:
    """(T, 3) triangles of a strip (``mode`` 5: every other triangle's first two vertices swapped, so all face the
    same way) or a fan (6: around the first vertex) of vertex ``order`` (N,); degenerate triangles (the stitches
    of joined strips) left out."""
    n = len(order)
    if n < 3:
        return np.zeros((0, 3), np.int64)
    k = np.arange(n - 2)
    if mode == _STRIP:
        odd = k % 2 == 1
        tris = np.stack([np.where(odd, order[k + 1], order[k]), np.where(odd, order[k], order[k + 1]),
                         order[k + 2]], 1)
    else:
        tris = np.stack([np.full(n - 2, order[0]), order[k + 1], order[k + 2]], 1)
    keep = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return tris[keep].astype(np.int64)


def _as_triangle_list(doc: dict, prim: dict, buf: AccessorBuffer) -> None:
    """A strip or fan primitive given a new index accessor of its triangles (the old one may be shared)."""
    if "indices" in prim:
        order = accessor_rows(doc, buf.source, prim["indices"]).reshape(-1).astype(np.int64)
    else:
        order = np.arange(int(doc["accessors"][prim["attributes"]["POSITION"]]["count"]), dtype=np.int64)
    tris = triangle_list(order, int(prim["mode"])).reshape(-1, 1)
    component = 5125 if len(tris) and tris.max() >= 65535 else 5123
    prim["indices"] = buf.add(tris, component, "SCALAR", ELEMENT_ARRAY_BUFFER)
    del prim["mode"]  # triangles, the default


def _decode_meshopt(view: dict, data: bytearray, label: str) -> None:
    """Fill ``view``'s bytes in ``data`` from its compressed range (both in the one joined buffer)."""
    packed = view["extensions"][MESHOPT]
    start = int(packed.get("byteOffset", 0))
    try:
        out = meshopt.decode_view(bytes(data[start:start + int(packed["byteLength"])]), int(packed["count"]),
                                  int(packed["byteStride"]), str(packed["mode"]), str(packed.get("filter", "NONE")))
    except meshopt.MeshoptError as exc:
        raise GltfDocumentError(f"{label}: its meshopt data does not decode ({exc})") from None
    offset, length = int(view.get("byteOffset", 0)), int(view["byteLength"])
    if len(out) != length or offset + length > len(data):
        raise GltfDocumentError(f"{label}: meshopt decoded {len(out)} bytes for a {length}-byte bufferView")
    data[offset:offset + length] = out
    del view["extensions"][MESHOPT]
    if not view["extensions"]:
        del view["extensions"]


def _decode_draco(doc: dict, binary: bytes, prim: dict, buf: AccessorBuffer, label: str) -> None:
    import DracoPy

    ext = prim["extensions"][DRACO]
    view = doc["bufferViews"][ext["bufferView"]]
    start = int(view.get("byteOffset", 0))
    try:
        mesh = DracoPy.decode(binary[start:start + int(view["byteLength"])])
    except Exception as exc:  # DracoPy raises its own and ValueError/RuntimeError on damaged data
        raise GltfDocumentError(f"{label}: its Draco data does not decode ({type(exc).__name__}: {exc})") from None
    for semantic, unique_id in (ext.get("attributes") or {}).items():
        index = (prim.get("attributes") or {}).get(semantic)
        found = mesh.get_attribute_by_unique_id(int(unique_id))
        if index is None or found is None:
            raise GltfDocumentError(f"{label}: the Draco attribute {semantic} is missing from its data or the file")
        rows = np.asarray(found["data"]).reshape(len(found["data"]), -1)
        acc = doc["accessors"][index]
        if rows.dtype == np.float32:
            acc.pop("normalized", None)
        if len(rows) != int(acc["count"]):
            raise GltfDocumentError(f"{label}: Draco decoded {len(rows)} values of {semantic}, the file names "
                                    f"{acc['count']}")
        buf.refill(index, rows, _DTYPE_COMPONENT.get(rows.dtype, FLOAT))
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 1)
    if "indices" in prim:
        component = 5125 if len(faces) and faces.max() >= 65535 else 5123
        buf.refill(prim["indices"], faces, component, ELEMENT_ARRAY_BUFFER)
    del prim["extensions"][DRACO]
    if not prim["extensions"]:
        del prim["extensions"]


def _dequantize(doc: dict, index: int, buf: AccessorBuffer) -> None:
    acc = doc["accessors"][index]
    rows = accessor_rows(doc, buf.source, index).astype(np.float64)
    if acc.get("normalized"):
        rows = np.maximum(rows / _NORMALIZED_MAX[acc["componentType"]], -1.0)
        del acc["normalized"]
    buf.refill(index, rows.astype(np.float32), FLOAT)


def _drop_extension(doc: dict, name: str) -> None:
    for key in ("extensionsUsed", "extensionsRequired"):
        names = [e for e in doc.get(key) or [] if e != name]
        if names:
            doc[key] = names
        else:
            doc.pop(key, None)


def decode(source: GltfSource) -> tuple[GltfSource, Decoded]:
    """``source``'s plain equivalent (a new document and buffer; ``source`` is not changed) and what changed.

    Raises:
        GltfDocumentError: Draco data that does not decode or does not match the accessors it fills, a quantized
            accessor that cannot be read, or Draco without DracoPy.
    """
    doc = copy.deepcopy(source.document)
    data = bytearray(source.binary)
    packed = _meshopt_views(doc)
    for k, view in enumerate(packed):
        _decode_meshopt(view, data, f"{source.name}, meshopt bufferView {k}")
    binary = bytes(data)
    buf = AccessorBuffer(doc, binary)
    draco = _draco_primitives(doc)
    if draco and not draco_available():
        raise GltfDocumentError(f"{source.name} is Draco-compressed and DracoPy is not installed (pip install "
                                "DracoPy)")
    try:
        for k, prim in enumerate(draco):
            _decode_draco(doc, binary, prim, buf, f"{source.name}, Draco primitive {k}")
        buf.source = bytes(buf.data)  # the dequantizing reads what Draco decoded
        quantized = _quantized(doc)
        for index in quantized:
            _dequantize(doc, index, buf)
        buf.source = bytes(buf.data)
        strips = _strips_and_fans(doc)
        for prim in strips:
            _as_triangle_list(doc, prim, buf)
    except AccessorError as exc:
        raise GltfDocumentError(f"{source.name}: {exc}") from None
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise GltfDocumentError(f"{source.name}: its compressed geometry is not laid out as glTF says "
                                f"({type(exc).__name__}: {exc})") from None
    dropped = []
    if packed:
        _drop_extension(doc, MESHOPT)
        dropped.append(MESHOPT)
    if draco and not _draco_primitives(doc):
        _drop_extension(doc, DRACO)
        dropped.append(DRACO)
    if QUANTIZATION in (doc.get("extensionsUsed") or []) and not _quantized(doc):
        _drop_extension(doc, QUANTIZATION)
        dropped.append(QUANTIZATION)
    buffers = doc.get("buffers") or [{}]
    doc["buffers"] = [{**buffers[0], "byteLength": len(buf.data)}]
    plain = GltfSource(source.name, doc, bytes(buf.data), None)
    return plain, Decoded(len(draco), len(quantized), tuple(dropped), len(packed), len(strips))
