"""The user's glTF document, read as it is: one JSON document and one binary buffer, images embedded.

trimesh reads a glTF's geometry but not its skins, animations, morph targets, cameras, lights, extensions or
extras (DESIGN.md §8), so an export rebuilt from the geometry gives back a static preview. :func:`read_document`
keeps the document beside the mesh (:class:`GltfSource`), a ``.gltf``'s buffers joined and its external images
embedded, so that :mod:`.writer` can return the same document with the painted image in place of the old one.

Why a reader and writer of our own over the GLB chunks rather than a glTF library: the round trip must keep what
the library does not model (unknown extensions, extras, key order, absent defaults) byte for byte, and a
document kept as plain JSON does; the format work is the GLB container (a 12-byte header and two chunks,
:func:`parse_glb`, :func:`glb_from`) and the joining of a ``.gltf``'s buffers.
"""

from __future__ import annotations

import base64
import binascii
import copy
import struct
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import torch

from ..errors import GTexError
from . import json_text

GLB_MAGIC = b"glTF"


_JSON_CHUNK = 0x4E4F534A


_BIN_CHUNK = 0x004E4942


#: The largest document read for write-back (the file is read whole into memory, as trimesh does).
MAX_DOCUMENT_BYTES = 2 * 2**30


#: meshopt compression: its bufferViews name a second byte range (the compressed data) in a buffer of their own.
_MESHOPT = "EXT_meshopt_compression"


_TRIANGLES = 4


class GltfDocumentError(GTexError):
    """A glTF document that cannot be carried to the export; the export then rebuilds the file from the mesh."""


@dataclass(frozen=True, eq=False)
class GltfSource:
    """A glTF document as read, kept beside the mesh for write-back.

    Attributes:
        name: the file's name (for messages).
        document: the JSON, as read, in one-buffer form (a ``.gltf``'s buffers joined, external images embedded);
            never modified.
        binary: the one buffer's bytes.
        uvs: (V, 2) the mesh's UVs when it was loaded (write-back as it is applies while the mesh still has
            these), or None for a file without UVs.
    """

    name: str
    document: dict
    binary: bytes
    uvs: torch.Tensor | None

    def paints(self, uvs: torch.Tensor | None) -> bool:
        """Whether a texture laid out in ``uvs`` lies in the file's own UVs (write-back as it is applies)."""
        if uvs is None or self.uvs is None:
            return False
        return uvs is self.uvs or (uvs.shape == self.uvs.shape and bool(torch.equal(uvs, self.uvs)))


def read_document(path: str, uvs: torch.Tensor | None = None) -> GltfSource:
    """The GLB or ``.gltf`` at ``path`` in one-buffer form. A ``.gltf``'s buffers and images are read only from
    ``data:`` URIs and files inside the file's own folder.

    Raises:
        GltfDocumentError: not a glTF 2.0 document, damaged chunks, references that cannot be read.
    """
    p = Path(path)
    size = p.stat().st_size
    if size > MAX_DOCUMENT_BYTES:
        raise GltfDocumentError(f"{p.name} is {size / 2**30:.1f} GiB, more than the "
                                f"{MAX_DOCUMENT_BYTES / 2**30:.0f} GiB kept for write-back")
    data = p.read_bytes()
    if data[:4] == GLB_MAGIC:
        doc, binary = parse_glb(data, p.name)
        doc = _embed(doc, [binary] if binary is not None else [], p)
    else:
        doc = _embed(_loads(data, p.name), None, p)
    binary = doc.pop("\0binary")
    version = str(doc.get("asset", {}).get("version", "")) if isinstance(doc.get("asset"), dict) else ""
    if not version.startswith("2."):
        raise GltfDocumentError(f"{p.name}: glTF version {version or '(none)'}, write-back reads 2.x")
    return GltfSource(p.name, doc, binary, uvs)


#: What a file rebuilt from the mesh keeps of these (trimesh writes no skins, animations, targets or cameras).
_MATERIAL_MAPS = ("normalTexture", "occlusionTexture", "emissiveTexture")


def rebuild_losses(doc: dict) -> list[str]:
    """What a file rebuilt from the mesh would drop of ``doc``, each as a short phrase ("2 skins", "the animation
    'Walk'", "the extension KHR_lights_punctual"): skins, animations, morph targets, cameras, material maps
    other than the base colour, and extensions."""
    out = []

    def counted(n: int, what: str) -> None:
        if n:
            out.append(f"{n} {what}{'s' if n > 1 else ''}")

    counted(len(doc.get("skins") or []), "skin")
    names = [a.get("name") for a in doc.get("animations") or [] if isinstance(a, dict)]
    if len(names) == 1 and isinstance(names[0], str):
        out.append(f"the animation {names[0]!r}")
    else:
        counted(len(names), "animation")
    counted(sum(len(p.get("targets") or []) for m in doc.get("meshes") or [] for p in m.get("primitives") or []),
            "morph target")
    counted(len(doc.get("cameras") or []), "camera")
    maps = {k for m in doc.get("materials") or [] if isinstance(m, dict) for k in _MATERIAL_MAPS if k in m}
    maps |= {"metallicRoughnessTexture" for m in doc.get("materials") or [] if isinstance(m, dict)
             and "metallicRoughnessTexture" in (m.get("pbrMetallicRoughness") or {})}
    out += [f"the {k[:-len('Texture')]} map" for k in sorted(maps)]
    out += [f"the extension {e}" for e in doc.get("extensionsUsed") or []]
    return out


def parse_glb(data: bytes, name: str = "GLB") -> tuple[dict, bytes | None]:
    """(JSON document, BIN chunk or None) of GLB bytes.

    Raises:
        GltfDocumentError: a damaged header or chunk, JSON that does not parse or is not JSON (``NaN``).
    """
    chunks = _glb_chunks(data, name)
    doc = _loads(chunks[0][1], name)
    binary = next((chunk for kind, chunk in chunks[1:] if kind == _BIN_CHUNK), None)
    return doc, binary


def glb_json(data: bytes, name: str = "GLB") -> bytes:
    """The JSON chunk of GLB bytes, unparsed.

    Raises:
        GltfDocumentError: a damaged header or chunk.
    """
    return _glb_chunks(data, name)[0][1]


def _glb_chunks(data: bytes, name: str) -> list[tuple[int, bytes]]:
    if len(data) < 20 or data[:4] != GLB_MAGIC:
        raise GltfDocumentError(f"{name}: not a GLB file")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2 or length > len(data):
        raise GltfDocumentError(f"{name}: GLB version {version}, length {length} of {len(data)} bytes")
    chunks = []
    offset = 12
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > length:
            raise GltfDocumentError(f"{name}: a GLB chunk runs past the end of the file")
        chunks.append((kind, data[offset + 8:offset + 8 + size]))
        offset += 8 + size
    if not chunks or chunks[0][0] != _JSON_CHUNK:
        raise GltfDocumentError(f"{name}: the first GLB chunk is not JSON")
    return chunks


def glb_from(document: dict, binary: bytes) -> bytes:
    """GLB bytes of a JSON document and its one buffer (chunks padded to 4 bytes: JSON with spaces, BIN with 0)."""
    text = json_text.dumps(document).encode("utf-8")
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), _JSON_CHUNK) + text
    if binary:
        padded = binary + b"\0" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(padded), _BIN_CHUNK) + padded
    return GLB_MAGIC + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _loads(data: bytes, name: str) -> dict:
    try:
        return json_text.loads(data, name)
    except json_text.JsonTextError as exc:
        raise GltfDocumentError(str(exc)) from None


def _read_uri(uri: str, folder: Path, name: str) -> bytes:
    if uri.startswith("data:"):
        head, _, payload = uri.partition(",")
        try:
            return base64.b64decode(payload, validate=True) if head.endswith(";base64") else unquote(payload).encode()
        except (binascii.Error, ValueError):
            raise GltfDocumentError(f"{name}: a data URI is not valid base64") from None
    if "\0" in unquote(uri):
        raise GltfDocumentError(f"{name}: the URI {uri!r} names a file with a NUL character in its name")
    root = folder.resolve()
    target = (folder / unquote(uri)).resolve()
    if root not in target.parents or not target.is_file():
        raise GltfDocumentError(f"{name}: {uri!r} is not a file inside the mesh's folder")
    return target.read_bytes()


def _embed(doc: dict, glb_buffers: list[bytes] | None, path: Path) -> dict:
    """A copy of ``doc`` with all its buffers joined into one (buffer 0, the GLB's BIN chunk when read from a GLB)
    and images given by URI embedded as bufferViews; the joined bytes under the key ``"\\0binary"``. A GLB with
    one buffer and embedded images is returned as it is (plus that key)."""
    doc = copy.deepcopy(doc)
    buffers = doc.get("buffers") or []
    if not isinstance(buffers, list):
        raise GltfDocumentError(f"{path.name}: 'buffers' is not a list")
    blobs: list[bytes] = []
    for k, buf in enumerate(buffers):
        if not isinstance(buf, dict):
            raise GltfDocumentError(f"{path.name}: buffer {k} is not an object")
        if "uri" in buf:
            blobs.append(_read_uri(str(buf["uri"]), path.parent, path.name))
        elif glb_buffers is not None and k == 0 and glb_buffers:
            blobs.append(glb_buffers[0])
        elif _MESHOPT in (doc.get("extensionsUsed") or []):  # a fallback buffer: the decoder fills it
            blobs.append(bytes(int(buf.get("byteLength", 0))))
        else:
            raise GltfDocumentError(f"{path.name}: buffer {k} has no data")
    starts, joined = [], bytearray()
    for blob in blobs:
        joined += b"\0" * (-len(joined) % 16)  # 16: keeps every bufferView's alignment for any component type
        starts.append(len(joined))
        joined += blob
    views = doc.get("bufferViews") or []
    if len(blobs) > 1 or any("uri" in b for b in buffers):
        for view in views:
            k = int(view.get("buffer", 0))
            if not 0 <= k < len(starts):
                raise GltfDocumentError(f"{path.name}: a bufferView names buffer {k} of {len(starts)}")
            view["buffer"] = 0
            view["byteOffset"] = starts[k] + int(view.get("byteOffset", 0))
            packed = (view.get("extensions") or {}).get(_MESHOPT)
            if isinstance(packed, dict):
                j = int(packed.get("buffer", 0))
                if not 0 <= j < len(starts):
                    raise GltfDocumentError(f"{path.name}: a meshopt bufferView names buffer {j} of {len(starts)}")
                packed["buffer"] = 0
                packed["byteOffset"] = starts[j] + int(packed.get("byteOffset", 0))
    for image in doc.get("images") or []:
        if isinstance(image, dict) and "uri" in image:
            data = _read_uri(str(image.pop("uri")), path.parent, path.name)
            joined += b"\0" * (-len(joined) % 16)
            views.append({"buffer": 0, "byteOffset": len(joined), "byteLength": len(data)})
            joined += data
            image["bufferView"] = len(views) - 1
            image.setdefault("mimeType", _sniff_mime(data))
    if views:
        doc["bufferViews"] = views
    if joined:
        doc["buffers"] = [{"byteLength": len(joined)}]
    elif "buffers" in doc:
        del doc["buffers"]
    doc["\0binary"] = bytes(joined)
    return doc


def _sniff_mime(data: bytes) -> str:
    return "image/png" if data[:8] == b"\x89PNG\r\n\x1a\n" else "image/jpeg"

