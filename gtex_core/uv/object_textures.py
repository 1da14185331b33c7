"""One texture per object: each object of a scene laid out in a UV atlas of its own and given its own texture,
resampled from the shared atlas it was painted in.

Game engines and DCC tools often want a material per object (swap one object's texture, stream objects apart).
Painting happens in one shared atlas (texture-space sampling needs one texture); this turns that atlas into one
texture per object at the export. Each object's side is chosen so it keeps the texel density it had in the atlas
(rounded up to a multiple of 64, at most the atlas side); instances that share texels share their texture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .. import render as grender
from ..geometry import GTexMesh
from . import layout as guv

#: Smallest side of an object's texture (an object that covers a few atlas texels still gets a usable image).
MIN_SIDE = 64


@dataclass(frozen=True)
class ObjectTexture:
    """One object's geometry, UV layout and texture.

    Attributes:
        part: the scene part (``SceneNode.part``) it belongs to.
        vertices: (N, 3) float64 world positions in the user's units.
        faces: (M, 3) int64 indices into ``vertices``, in the order of the part's faces in the mesh.
        uvs: (N, 2) float64 v-up texture coordinates into ``texture``.
        texture: (S, S, 3) float32 in [0, 1], row 0 is v = 1.
        normals: (N, 3) float32 unit normals to export (the mesh's :attr:`~.mesh.GTexMesh.export_normals`).
    """

    part: int
    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    texture: torch.Tensor
    normals: np.ndarray


def object_side(texels: int, atlas_texels: int, atlas_side: int) -> int:
    """The side of an object's texture that keeps its density: ``atlas_side`` x sqrt(its share of the atlas's
    chart texels), rounded up to a multiple of 64, between :data:`MIN_SIDE` and ``atlas_side``."""
    if atlas_texels <= 0:
        return max(MIN_SIDE, min(atlas_side, MIN_SIDE))
    side = atlas_side * math.sqrt(max(texels, 0) / atlas_texels)
    return int(min(atlas_side, max(MIN_SIDE, math.ceil(side / 64.0) * 64)))


def split_textures(mesh: GTexMesh, texture: torch.Tensor, padding: int = 4) -> dict[int, ObjectTexture]:
    """Each texel-owning part of ``mesh``'s scene re-laid by xatlas alone and its texture resampled from ``texture``.

    Args:
        mesh: a mesh with a scene (``mesh.scene``) and UVs.
        texture: (H, W, 3) in [0, 1], the shared atlas in ``mesh.uvs``.
        padding: texels between charts in each object's texture.
    Returns:
        part -> :class:`ObjectTexture` for every part that owns texels (instances that share an earlier
        instance's texels map to that instance in ``mesh.instance_of``).
    """
    if mesh.scene is None:
        raise guv.UVError(f"{mesh.source} is one object; one texture per object needs a scene of several")
    uvs = mesh.require_uvs("one texture per object")
    if texture.ndim != 3 or texture.shape[-1] < 3:
        raise guv.UVError(f"the atlas must have shape (H, W, 3), got {tuple(texture.shape)}")
    height, width = int(texture.shape[0]), int(texture.shape[1])
    side_t = max(64, int(math.sqrt(height * width)))  # a non-square atlas's density in square terms
    part_of = mesh.scene.face_part
    owned = grender.rasterize_uv(mesh, width, height).face_id
    owned_part = torch.where(owned >= 0, part_of[owned.clamp_min(0)], torch.full_like(owned, -1))
    atlas_texels = int((owned_part >= 0).sum())
    texels_of = torch.bincount(owned_part[owned_part >= 0], minlength=len(mesh.part_faces))
    owners = sorted(set(mesh.instance_of.values()))
    out: dict[int, ObjectTexture] = {}
    for part in owners:
        face_ids = mesh.part_faces[part]
        if face_ids.numel() == 0:  # all its faces dropped as degenerate: nothing to texture
            continue
        faces = mesh.faces[face_ids]
        used, remap = torch.unique(faces.reshape(-1), return_inverse=True)
        own = mesh.replace(vertices=mesh.vertices[used].contiguous(), faces=remap.reshape(-1, 3).contiguous(),
                           uvs=None, texture=None, scene=None, geometry_count=1, notes=(),
                           normals=mesh.export_normals[used].contiguous(), source_document=None,
                           vertex_origins=None, partial_uvs=None, materials=None)
        side = object_side(int(texels_of[part]), atlas_texels, side_t)
        while True:  # a small side for an object of many charts can overflow one atlas: grow it
            try:
                laid = guv.xatlas_unwrap(own, guv.UnwrapOptions(texture_size=side, padding=padding))
                break
            except guv.UVError:
                if side >= max(side_t, 4096):
                    raise
                side *= 2
        frags = grender.rasterize_uv(laid, side)
        corners = uvs[faces].double()  # (M, 3, 2): xatlas keeps the face order, so face k is the part's face k
        where = (frags.bary.double()[..., None] * corners[frags.face_id.clamp_min(0)]).sum(dim=-2)
        colour = grender.sample_texture(texture.float(), where.float())
        colour = torch.where(frags.mask[..., None], colour, torch.zeros_like(colour))
        tex = guv.fill_gutters(colour, frags.mask)
        out[part] = ObjectTexture(part, laid.original_vertices().numpy(), laid.faces.numpy(),
                                  laid.require_uvs("its own texture").numpy().astype(np.float64), tex,
                                  laid.export_normals.numpy())
    return out
