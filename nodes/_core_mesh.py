"""ComfyUI's core MESH in and out: a host type, so its conversion lives on the node side (the core never sees it).

:func:`mesh_from_comfy` reads a core MESH (batch of one) into a :class:`~..gtex_core.geometry.mesh.GTexMesh`;
:func:`comfy_mesh_fields` gives the fields of one back (``_host.make_core_mesh`` builds the host's object). The
conventions meet here: a MESH's UVs are glTF's (v = 0 at the image's top row), ours are v-up; texture rows are
the same in both (row 0 is v = 1). Nothing here imports ComfyUI: the MESH is read by its field names.
"""

from __future__ import annotations

import logging

import torch

from ..gtex_core import LOGGER_NAME
from ..gtex_core.geometry import GTexMesh, MeshError, mesh_from_arrays, texture_to_tensor

log = logging.getLogger(LOGGER_NAME)


def _single_item(value, name: str, source: str, count: int | None = None) -> torch.Tensor:
    """Item 0 of a batched (1, ...) core MESH field, trimmed to ``count`` rows (padded batches); refuses B > 1."""
    t = torch.as_tensor(value)
    if t.ndim == (4 if name == "texture" else 3):  # batched; unbatched (V, 3) / (H, W, 3) pass as they are
        if t.shape[0] != 1:
            raise MeshError(
                f"{source}: the MESH holds a batch of {t.shape[0]} meshes ({name} has shape {tuple(t.shape)}); "
                "GenesisTex textures one mesh at a time. Split the batch first."
            )
        t = t[0]
    if count is not None:
        t = t[: int(count)]
    return t


def _batch_count(mesh_obj, name: str):
    counts = getattr(mesh_obj, name, None)
    if counts is None:
        return None
    flat = torch.as_tensor(counts).reshape(-1)
    return int(flat[0]) if flat.numel() else None


def mesh_from_comfy(mesh_obj, source: str = "MESH input") -> GTexMesh:
    """Convert ComfyUI core's MESH with batch size 1.

    Reads ``.vertices`` (B, V, 3) and ``.faces`` (B, F, 3), which every host's MESH has, and, where the host's
    MESH carries them, ``.uvs`` (B, V, 2) in glTF's convention (v = 0 is the image's top row),
    ``.texture`` (B, H, W, 3) and ``.vertex_counts`` / ``.face_counts`` (padded batches). UVs become v-up;
    the texture keeps its rows (row 0 is v = 1 in both conventions). Vertex colours are not a texture: a note
    says they were left out.

    Raises:
        MeshError: not a MESH, a batch of more than one mesh, or invalid geometry (see :func:`mesh_from_arrays`).
    """
    verts = getattr(mesh_obj, "vertices", None)
    faces = getattr(mesh_obj, "faces", None)
    if verts is None or faces is None:
        raise MeshError(
            f"{source}: expected a core MESH with .vertices and .faces, got {type(mesh_obj).__name__}."
        )
    n_verts, n_faces = _batch_count(mesh_obj, "vertex_counts"), _batch_count(mesh_obj, "face_counts")
    v = _single_item(verts, "vertices", source, n_verts)
    f = _single_item(faces, "faces", source, n_faces)
    notes = []
    uvs = getattr(mesh_obj, "uvs", None)
    texture = getattr(mesh_obj, "texture", None)
    uv = None
    if uvs is not None:
        uv = _single_item(uvs, "uvs", source, n_verts).double().clone()
        if uv.ndim == 2 and uv.shape[-1] == 2:
            uv[:, 1] = 1.0 - uv[:, 1]  # glTF v runs down the image; ours runs up
    tex = None
    if texture is not None:
        tex = _single_item(texture, "texture", source)
        if tex.ndim != 3 or tex.shape[-1] not in (3, 4):
            raise MeshError(
                f"{source}: the MESH's texture must have shape (1, H, W, 3) like an IMAGE, got "
                f"{tuple(torch.as_tensor(texture).shape)}."
            )
        if uv is None:
            notes.append("left out the MESH's texture: the MESH has no UVs to place it")
            tex = None
    if getattr(mesh_obj, "vertex_colors", None) is not None:
        notes.append("left out the MESH's vertex colours (GenesisTex paints a texture)")
    for note in notes:  # logged once, here; mesh_from_arrays logs only the notes of its own validation
        log.info("%s: %s", source, note)
    return mesh_from_arrays(v, f, uvs=uv, texture=tex, source=source, notes=tuple(notes))


def comfy_mesh_fields(mesh: GTexMesh, texture: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    """The fields of a core MESH (batch of one) for ``mesh`` in the user's units.

    Returns ``vertices`` (1, V, 3) float32, ``faces`` (1, F, 3) int64 and, when the mesh has UVs, ``uvs``
    (1, V, 2) in glTF's convention (v = 0 at the image's top row) and ``texture`` (1, H, W, 3) float32 in
    [0, 1] (``texture``, else the mesh's own). The inverse of :func:`mesh_from_comfy`.
    """
    out = {
        "vertices": mesh.original_vertices().float().unsqueeze(0).contiguous(),
        "faces": mesh.faces.long().unsqueeze(0).contiguous(),
    }
    if mesh.uvs is not None:
        uv = mesh.uvs.clone().float()
        uv[:, 1] = 1.0 - uv[:, 1]
        out["uvs"] = uv.unsqueeze(0).contiguous()
        tex = texture if texture is not None else mesh.texture
        if tex is not None:
            out["texture"] = texture_to_tensor(tex).unsqueeze(0).contiguous()
    return out
