"""The textured asset on disk: the route (write back, re-index, rebuild) and never-overwriting files.

The textured asset written to disk, never overwriting and never leaving its folder: safe names, claimed files and
the sidecar (``files``), and the route — the user's document written back, re-indexed then written back, or a file
rebuilt from the mesh (``rebuild``) — with GLB and OBJ payloads (``route``).
"""

from . import files, rebuild, route
from .files import (
    NAME_BYTES,
    SIDECAR_EXT,
    SIDECAR_FORMAT,
    SIDECAR_VERSION,
    ExportError,
    ExportResult,
    ExportSidecar,
    mtl_safe_name,
    read_glb_metadata,
    read_sidecar,
    sidecar_data,
    sidecar_path,
    texture_to_png,
    validate_prefix,
)
from .route import (
    export_mesh,
    export_route,
    glb_bytes,
    glb_export,
    obj_payloads,
    write_back_applies,
)

__all__ = [
    "ExportError", "ExportResult", "ExportSidecar", "NAME_BYTES", "SIDECAR_EXT", "SIDECAR_FORMAT",
    "SIDECAR_VERSION", "export_mesh", "export_route", "files", "glb_bytes", "glb_export", "mtl_safe_name",
    "obj_payloads", "read_glb_metadata", "read_sidecar", "rebuild", "route", "sidecar_data", "sidecar_path",
    "texture_to_png", "validate_prefix", "write_back_applies",
]
