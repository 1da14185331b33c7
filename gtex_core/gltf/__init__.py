"""The user's glTF document: read as it is, written back with the painted base colour, re-indexed.

The user's glTF document kept as read and written back: reading a GLB/glTF into one-buffer form with its images
embedded (``document``; its JSON read and written by ``json_text``, so that what parses is written back valid),
checking what a file asks of its reader before trimesh reads it (``checks``), decoding Draco and quantized
geometry into plain accessors (``decode``; accessors read and appended by ``accessors``), writing the painted base
colour back into it (``writer``), and re-indexing its primitives to a new UV layout while every other attribute,
morph target and skin stays (``reindex``). Pure JSON and bytes: no mesh model beyond the normals it adds.
"""

from . import accessors, checks, decode, document, json_text, maps, reindex, tangents, writer
from .checks import GltfUnreadableError, check_readable
from .document import (
    GLB_MAGIC,
    MAX_DOCUMENT_BYTES,
    GltfDocumentError,
    GltfSource,
    glb_from,
    parse_glb,
    read_document,
    rebuild_losses,
)
from .writer import (
    WriteBack,
    painted_materials,
    write_back,
)

__all__ = [
    "GLB_MAGIC", "GltfDocumentError", "GltfSource", "GltfUnreadableError", "MAX_DOCUMENT_BYTES", "WriteBack",
    "accessors", "check_readable", "checks", "decode", "document", "glb_from", "json_text", "maps",
    "painted_materials", "tangents", "parse_glb", "read_document", "rebuild_losses", "reindex", "write_back",
    "writer",
]
