"""What a glTF file asks of its reader, checked before trimesh reads it: the extensions it requires and the way
its primitives are drawn.

trimesh reads what it does not understand as something else: a Draco-compressed primitive as placeholder zeros
when DracoPy is missing ("all faces are degenerate"; with it, :mod:`.decode` decodes it first), KTX2 textures and
GPU instances not at all, and an invalid primitive mode as a TypeError. :func:`check_readable` names such a
file's cause in one line instead, before any work starts.
"""

from __future__ import annotations

from pathlib import Path

from ..geometry import MeshError
from . import decode as gltf_decode
from . import json_text
from .document import GLB_MAGIC, GltfDocumentError, glb_json

#: Required extensions the reader handles, or that change nothing it reads (material looks, lights, metadata).
READ_EXTENSIONS = frozenset({
    "KHR_texture_transform", "KHR_mesh_quantization", "EXT_meshopt_compression", "EXT_texture_webp",
    "KHR_lights_punctual", "KHR_materials_variants", "KHR_xmp_json_ld", "KHR_animation_pointer",
})
#: Every KHR_materials_* extension changes how a material looks, not the geometry or UVs that are painted.
_MATERIAL_PREFIX = "KHR_materials_"
#: What to do about the required extensions users meet most (the others get a general hint).
_HINTS = {
    "KHR_draco_mesh_compression": "Draco-compressed geometry is read with DracoPy, which is not installed here "
                                  "(pip install DracoPy), or export without compression (Blender's glTF "
                                  "exporter: Compression off)",
    "KHR_texture_basisu": "KTX2/Basis textures cannot be decoded here; export the textures as PNG or JPEG",
    "EXT_mesh_gpu_instancing": "GPU instances are not read; export the instances as separate objects",
}
_MODES = {0: "points", 1: "lines", 2: "line loop", 3: "line strip", 4: "triangles", 5: "triangle strip",
          6: "triangle fan"}


class GltfUnreadableError(MeshError):
    """A glTF file the reader would misread: an extension it requires or a primitive it cannot read."""


def read_json(path: str) -> dict:
    """The JSON document of the GLB or ``.gltf`` at ``path`` (numbers beyond a double, and the ``NaN`` that
    trimesh writes in accessor bounds, kept as written).

    Raises:
        GltfUnreadableError: damaged GLB chunks or JSON that does not parse.
    """
    p = Path(path)
    data = p.read_bytes()
    try:
        if data[:4] == GLB_MAGIC:
            data = glb_json(data, p.name)
        return json_text.loads(data, p.name, literals=True)
    except (GltfDocumentError, json_text.JsonTextError) as exc:
        raise GltfUnreadableError(str(exc)) from None


def unread_extensions(doc: dict) -> list[str]:
    """The extensions ``doc`` requires that the reader does not handle, in the file's order."""
    required = doc.get("extensionsRequired") or []
    if not isinstance(required, list):
        return ["(extensionsRequired is not a list)"]
    return [str(e) for e in required
            if not (str(e) in READ_EXTENSIONS or str(e).startswith(_MATERIAL_PREFIX)
                    or (str(e) == gltf_decode.DRACO and gltf_decode.draco_available()))]


def check_readable(doc: dict, name: str) -> None:
    """Refuse a document the reader would misread, naming the extension or primitive and what to do.

    Raises:
        GltfUnreadableError: a required extension not read (:data:`READ_EXTENSIONS`), a primitive's mode that is
            not an integer 0-6 (points and lines are left out of the mesh; strips and fans are read as triangle
            lists, :mod:`.decode`).
    """
    unread = unread_extensions(doc)
    if unread:
        first = unread[0]
        hint = _HINTS.get(first, "re-export the file without it")
        more = f" (and {', '.join(unread[1:])})" if len(unread) > 1 else ""
        raise GltfUnreadableError(f"{name} requires the glTF extension {first}{more}, which GenesisTex does not "
                                  f"read: {hint}.")
    meshes = doc.get("meshes") or []
    if not isinstance(meshes, list):
        raise GltfUnreadableError(f"{name}: 'meshes' is not a list")
    for m, mesh in enumerate(meshes):
        prims = mesh.get("primitives") if isinstance(mesh, dict) else None
        if not isinstance(prims, list):
            raise GltfUnreadableError(f"{name}: mesh {m} has no list of primitives")
        label = f"mesh {m}" + (f" ({mesh['name']!r})" if isinstance(mesh.get("name"), str) else "")
        for k, prim in enumerate(prims):
            if not isinstance(prim, dict):
                raise GltfUnreadableError(f"{name}: primitive {k} of {label} is not an object")
            mode = prim.get("mode", 4)
            if isinstance(mode, bool) or not isinstance(mode, int) or mode not in _MODES:
                raise GltfUnreadableError(f"{name}: primitive {k} of {label} has mode {mode!r}; glTF's modes are "
                                          "the integers 0-6 (4: triangles). Re-export the file.")


def _number_list(value) -> bool:
    return all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)


def for_trimesh(doc: dict) -> dict | None:
    """A copy of ``doc`` without what trimesh misreads in valid files, or None when it has none of it: trimesh
    turns every list in a material (its ``extras`` included, which glTF lets hold anything) into a float array,
    so ``"extras": ["gold"]`` on a material made loading fail. Only trimesh reads the copy; the write-back keeps
    the document as it is."""
    materials = doc.get("materials")
    if not isinstance(materials, list):
        return None

    def misread(table) -> list[str]:
        return [k for k, v in table.items() if k == "extras" or (isinstance(v, list) and not _number_list(v))] \
            if isinstance(table, dict) else []

    if not any(misread(m) or misread(m.get("pbrMetallicRoughness")) for m in materials if isinstance(m, dict)):
        return None
    out = dict(doc)
    out["materials"] = []
    for m in materials:
        if isinstance(m, dict):
            m = {k: v for k, v in m.items() if k not in misread(m)}
            pbr = m.get("pbrMetallicRoughness")
            if isinstance(pbr, dict):
                m["pbrMetallicRoughness"] = {k: v for k, v in pbr.items() if k not in misread(pbr)}
        out["materials"].append(m)
    return out
