"""Mirrored and stacked UVs kept: the faces that share texels laid out in layers, each texel painted from every
surface point that uses it.

Symmetric characters, both sides of a wheel and tiling trims put several surface parts on the same texels (the
Khronos Duck shares 94 % of its covered texels). Unwrapping such a file throws away the user's texture space and
every other map laid out in it; instead the faces are cut into *islands* (faces joined by shared vertices and the
same UV orientation, so the two halves of a mirrored chart part along their mirror seam even where they share the
seam's vertices) and the islands are placed greedily, largest first, into layers in which they do not overlap
(:func:`shared_texel_layers`). Layer 0 owns the texels; each further layer is one more surface point for the texels
it covers, merged the way instances that share texels are (the view that sees a texel most directly on any of its
points paints it: one colour from every side).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..geometry import GTexMesh
from ..render.raster import face_pixels
from ..support.grid import uv_to_pixels

#: Share of an island's texels that may already be taken in a layer it joins (its rim touching a neighbour's).
ISLAND_OVERLAP = 0.02
#: Layers beyond which a layout is not called mirrored or stacked (a chart folded onto itself, or noise).
MAX_LAYERS = 8


@dataclass(frozen=True)
class SharedTexels:
    """The layers of a layout whose charts share texels.

    Attributes:
        layers: (F_k,) int64 face indices of each layer after the first (the faces that keep the first layer's
            texels are the rest of ``mesh.texel_faces``).
        shared: share of the covered texels that several faces use.
        residual: share of the covered texels that several faces of one layer still use (a chart overlapping
            itself); the layout is kept only when it is small.
    """

    layers: tuple[torch.Tensor, ...]
    shared: float
    residual: float


def _islands(faces: np.ndarray, uvs: np.ndarray) -> np.ndarray:
    """(F,) island label of each face: connected through shared vertices, and of the same UV orientation."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a, b, c = (uvs[faces[:, k]] for k in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    side = (area > 0).astype(np.int64)
    n = len(faces)
    # a node per (vertex, orientation); each face joins its three corners' nodes and a node of its own
    corner = faces.reshape(-1) * 2 + np.repeat(side, 3)
    node_face = len(uvs) * 2 + np.arange(n)
    rows = np.repeat(node_face, 3)
    graph = coo_matrix((np.ones(3 * n), (rows, corner)), shape=(len(uvs) * 2 + n,) * 2)
    _, labels = connected_components(graph, directed=False)
    return np.unique(labels[node_face], return_inverse=True)[1].reshape(-1)


def shared_texel_layers(mesh: GTexMesh, resolution: int = 512) -> SharedTexels | None:
    """The layers of ``mesh``'s UV layout (instances sharing texels left to their own rule), or None when no two
    faces share texels at ``resolution``² or the sharing does not fall into islands (more than :data:`MAX_LAYERS`
    layers)."""
    uvs = mesh.require_uvs("the shared-texel check")
    owners = mesh.texel_faces
    faces = mesh.faces[owners]
    face, pix = face_pixels(uv_to_pixels(uvs.clamp(0, 1), resolution), faces, resolution, resolution)
    face_np, pix_np = face.numpy(), pix.numpy()
    counts = np.bincount(pix_np, minlength=resolution * resolution)
    covered = int((counts > 0).sum())
    if covered == 0 or not (counts > 1).any():
        return None
    island = _islands(faces.numpy(), uvs.numpy())
    n_islands = int(island.max()) + 1
    of = island[face_np]
    order = np.argsort(of, kind="stable")
    starts = np.searchsorted(of[order], np.arange(n_islands + 1))
    texels = [np.unique(pix_np[order[starts[i]:starts[i + 1]]]) for i in range(n_islands)]
    taken: list[np.ndarray] = []
    layer_of = np.zeros(n_islands, np.int64)
    for i in sorted(range(n_islands), key=lambda k: -len(texels[k])):
        px = texels[i]
        for k, occupied in enumerate(taken):
            if len(px) == 0 or occupied[px].mean() <= ISLAND_OVERLAP:
                occupied[px] = True
                layer_of[i] = k
                break
        else:
            if len(taken) == MAX_LAYERS:
                return None
            taken.append(np.zeros(resolution * resolution, bool))
            taken[-1][px] = True
            layer_of[i] = len(taken) - 1
    face_layer = layer_of[island]
    within = np.bincount(face_layer[face_np] * resolution * resolution + pix_np,
                         minlength=len(taken) * resolution * resolution)
    residual = float((within > 1).sum()) / covered
    layers = tuple(owners[torch.from_numpy(np.flatnonzero(face_layer == k))] for k in range(1, len(taken)))
    return SharedTexels(layers, float((counts > 1).sum()) / covered, residual)
