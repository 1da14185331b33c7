"""Tangent frames of a UV layout: the frame a tangent-space normal map is read in.

glTF reads a normal map in the tangent frame of its primitive: T along +u, B = cross(N, T) * w along the image's
"up" (+v in v-up coordinates; glTF's ``TEXCOORD`` v runs down), N the vertex normal. :func:`vertex_tangents` gives
that frame per vertex (per-triangle UV derivatives accumulated per vertex, made orthogonal to the normal,
handedness in w); the tangent-space bake and the export's ``TANGENT`` both use it, so map and frame agree.
"""

from __future__ import annotations

import numpy as np


def vertex_tangents(positions: np.ndarray, normals: np.ndarray, uvs_up: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 4) float32 unit tangents (xyz) and handedness (w = +-1) of a triangle mesh.

    Args:
        positions: (V, 3) vertex positions.
        normals: (V, 3) unit vertex normals.
        uvs_up: (V, 2) texture coordinates with v up (glTF's ``TEXCOORD`` is v-down: pass ``1 - v``).
        faces: (F, 3) vertex indices.
    """
    p = np.asarray(positions, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    uv = np.asarray(uvs_up, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e1, e2 = p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]]
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    ok = np.abs(det) > 1e-20
    r = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)[:, None]
    t_face = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * r
    b_face = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * r
    t_acc, b_acc = np.zeros_like(p), np.zeros_like(p)
    for k in range(3):
        np.add.at(t_acc, f[:, k], t_face)
        np.add.at(b_acc, f[:, k], b_face)
    t = t_acc - n * (n * t_acc).sum(1, keepdims=True)
    length = np.linalg.norm(t, axis=1, keepdims=True)
    # a vertex whose triangles give no direction (degenerate UVs): any unit vector perpendicular to its normal
    fallback = np.cross(n, np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    fallback /= np.maximum(np.linalg.norm(fallback, axis=1, keepdims=True), 1e-12)
    t = np.where(length > 1e-12, t / np.maximum(length, 1e-12), fallback)
    w = np.where((np.cross(n, t) * b_acc).sum(1) < 0.0, -1.0, 1.0)
    return np.c_[t, w].astype(np.float32)
