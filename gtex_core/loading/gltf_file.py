"""A glTF file's side of loading: what it asks of its reader, its compressed geometry decoded, and its document
kept for write-back.

:func:`open_gltf` refuses a file the reader would misread (:func:`~..gltf.checks.check_readable`) and, for a file
with Draco or quantized geometry, gives its plain equivalent (:func:`~..gltf.decode.decode`) as GLB bytes for
trimesh and as the document the export writes back, so both read the same data. :func:`keep_document` keeps the
document beside the mesh, its geometries tagged with their vertices' origins in it.
"""

from __future__ import annotations

from dataclasses import dataclass

from .. import gltf as gltf_document
from ..geometry import MeshError
from ..gltf import checks as gltf_checks
from ..gltf import decode as gltf_decode
from ..gltf import reindex as gltf_reindex


@dataclass(frozen=True, eq=False)
class OpenedGltf:
    """A glTF file checked for reading.

    Attributes:
        plain: its decoded document (Draco and quantized geometry made plain; the document as read when it needs
            no decoding but trimesh would misread it), or None.
        glb: ``plain`` as GLB bytes for trimesh (without what it misreads), or None (trimesh reads the file).
        note: what the decoding changed and what the export writes back ("" when nothing was decoded).
    """

    plain: gltf_document.GltfSource | None = None
    glb: bytes | None = None
    note: str = ""


def open_gltf(path: str, name: str) -> OpenedGltf:
    """The file at ``path`` checked, and decoded when its geometry is compressed or quantized.

    Raises:
        MeshError: a required extension or primitive not read (:class:`~..gltf.GltfUnreadableError`), or
            compressed geometry that cannot be decoded (naming why).
    """
    doc = gltf_checks.read_json(path)
    gltf_checks.check_readable(doc, name)
    if not gltf_decode.needs_decoding(doc):
        if gltf_checks.for_trimesh(doc) is None:
            return OpenedGltf()
        try:  # trimesh would misread it: it reads a copy without that (the write-back keeps the file as it is)
            source = gltf_document.read_document(path)
        except gltf_document.GltfDocumentError:
            return OpenedGltf()  # trimesh reads the file; keeping the document fails the same way, with a note
        return OpenedGltf(source, _glb_for_trimesh(source))
    try:
        source = gltf_document.read_document(path)
        plain, decoded = gltf_decode.decode(source)
    except gltf_document.GltfDocumentError as exc:
        raise MeshError(f"{name}: its compressed or quantized geometry cannot be decoded: {exc}") from None
    return OpenedGltf(plain, _glb_for_trimesh(plain), decoded.note(len(source.binary), len(plain.binary)))


def _glb_for_trimesh(source: gltf_document.GltfSource) -> bytes:
    """``source`` as GLB bytes for trimesh, without what it misreads (:func:`~..gltf.checks.for_trimesh`)."""
    return gltf_document.glb_from(gltf_checks.for_trimesh(source.document) or source.document, source.binary)


@dataclass(frozen=True, eq=False)
class KeptDocument:
    """What :func:`keep_document` found: the document kept (or None) and the facts for the load notes."""

    source: gltf_document.GltfSource | None
    why_not: str = ""
    tangents: int = 0


def keep_document(path: str, scene, opened: OpenedGltf) -> KeptDocument:
    """The file's glTF document (the decoded one when there is one), its geometries tagged with their vertices'
    origins in it (before trimesh's processing renumbers them); not kept, with the reason, when it cannot be (the
    export then rebuilds the file)."""
    source = opened.plain
    if source is None:
        try:
            source = gltf_document.read_document(path)
        except (gltf_document.GltfDocumentError, OSError) as exc:
            return KeptDocument(None, "the export rebuilds the file from the mesh (skins, animations and "
                                f"extensions are not kept): {exc}")
    gltf_reindex.tag_origins(scene.geometry.values(), source.document, source.binary)
    tangents = sum("TANGENT" in (p.get("attributes") or {}) for p in gltf_reindex.primitives(source.document))
    return KeptDocument(source, "", tangents)
