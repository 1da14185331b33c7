"""Normal maps' tangent frames written as ``TANGENT``.

A file that gives no ``TANGENT`` leaves a normal map's frame to each viewer's own generator (the validator warns:
non-portable), so the export writes the frame the map was baked in: :func:`~..geometry.tangents.vertex_tangents`
of each primitive's own positions, normals and UVs, the function the tangent-space bake uses.
"""

from __future__ import annotations

import numpy as np

from ..geometry.tangents import vertex_tangents
from .accessors import ARRAY_BUFFER, FLOAT, INDEX_TYPES, AccessorBuffer, AccessorError, accessor_rows
from .document import _TRIANGLES


def add_tangents(doc: dict, binary: bytes, materials: set[int]) -> tuple[bytes, int]:
    """A ``TANGENT`` accessor (in the primitive's own frame) for every triangle primitive whose material is in
    ``materials`` and that has float positions, normals and ``TEXCOORD_0`` (any tangents it had are replaced: the
    map was made in this frame). ``doc`` changes in place. Returns the grown buffer and how many got them."""
    buf = AccessorBuffer(doc, binary)
    added = 0
    for mesh in doc.get("meshes") or []:
        for prim in mesh.get("primitives") or []:
            attrs = prim.get("attributes") or {}
            if (prim.get("material") not in materials or int(prim.get("mode", _TRIANGLES)) != _TRIANGLES
                    or not {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(attrs)):
                continue
            try:
                pos = accessor_rows(doc, binary, attrs["POSITION"])
                nrm = accessor_rows(doc, binary, attrs["NORMAL"])
                uv = accessor_rows(doc, binary, attrs["TEXCOORD_0"])
                if "indices" in prim:
                    kind = doc["accessors"][prim["indices"]].get("componentType")
                    if kind not in INDEX_TYPES:
                        continue
                    faces = accessor_rows(doc, binary, prim["indices"]).reshape(-1)
                else:
                    faces = np.arange(len(pos))
            except AccessorError:
                continue
            if not all(a.dtype == np.float32 for a in (pos, nrm, uv)) or len(faces) % 3:
                continue  # quantized data: left to the viewer
            up = np.c_[uv[:, 0], 1.0 - uv[:, 1]]
            attrs["TANGENT"] = buf.add(vertex_tangents(pos, nrm, up, faces.reshape(-1, 3)), FLOAT, "VEC4",
                                       ARRAY_BUFFER)
            added += 1
    return bytes(buf.data), added
