"""The rules of scene instances (and mirrored or stacked charts) that share texels.

A scene that places one geometry several times (glTF instancing) gives each placement its own faces in the
flattened :class:`~.mesh.GTexMesh`. When the instances keep the file's own UVs they land on the same texels: one
texel then has several surface points. These rules say which part shares whose texels and give the face subsets
in which every texel has at most one surface point. :class:`~.mesh.GTexMesh` exposes them as cached properties
(``instance_of``, ``texel_faces``, ``instance_layers``); this module holds no state.
"""

from __future__ import annotations

import typing

import torch

if typing.TYPE_CHECKING:  # the data model imports this module; the type is only needed by the checker
    from .mesh import GTexMesh


def instance_of(mesh: GTexMesh) -> dict[int, int]:
    """Scene part -> the part whose texels it shares: an instance of a geometry whose faces carry the same UVs as
    an earlier instance (the file's own UVs) shares that one's texels; every other part maps to itself. Empty
    without a scene or UVs."""
    if mesh.scene is None or mesh.uvs is None:
        return {}
    corners = {}
    out: dict[int, int] = {}
    first_of: dict[str, int] = {}
    for node in mesh.scene.nodes:
        if node.part < 0:
            continue
        corners[node.part] = mesh.uvs[mesh.faces[mesh.part_faces[node.part]]]
        primary = first_of.setdefault(node.geometry, node.part)
        a, b = corners[primary], corners[node.part]
        # a mirrored instance (negative determinant) has its winding reversed by the flattening: c, b, a
        same = primary != node.part and a.numel() > 0 and a.shape == b.shape and (
            bool(torch.allclose(a, b, atol=1e-6)) or bool(torch.allclose(a, b.flip(1), atol=1e-6)))
        out[node.part] = primary if same else node.part
    return out


def texel_faces(mesh: GTexMesh) -> torch.Tensor:
    """(F',) int64 indices of the faces that own texels in the UV layout: all faces, less those of instances that
    share an earlier instance's texels (:func:`instance_of`) and those of mirrored or stacked charts in further
    layers (``mesh.shared_texel_layers``), so each texel has one surface point."""
    shared = [p for p, q in mesh.instance_of.items() if p != q]
    keep = torch.ones(mesh.num_faces, dtype=torch.bool)
    if shared:
        assert mesh.scene is not None
        keep &= ~torch.isin(mesh.scene.face_part, torch.tensor(shared))
    for layer in mesh.shared_texel_layers:
        keep[layer] = False
    if bool(keep.all()):
        return torch.arange(mesh.num_faces)
    return keep.nonzero().squeeze(1)


def instance_layers(mesh: GTexMesh) -> list[torch.Tensor]:
    """Face subsets, each giving every texel at most one surface point: :func:`texel_faces` first, then the
    mirrored or stacked charts' layers, then one per further instance (the k-th instance of every geometry whose
    instances share texels). Work that must reach every surface point of a shared texel (a mask drawn on any of
    them) runs once per layer."""
    layers = [mesh.texel_faces, *mesh.shared_texel_layers]
    groups: dict[int, list[int]] = {}
    for part, owner in mesh.instance_of.items():
        if part != owner:
            groups.setdefault(owner, []).append(part)
    for k in range(max((len(g) for g in groups.values()), default=0)):
        faces = torch.cat([mesh.part_faces[g[k]] for g in groups.values() if len(g) > k]).sort().values
        if faces.numel():
            layers.append(faces)
    return layers
