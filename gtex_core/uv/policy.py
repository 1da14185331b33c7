"""The UV policy: keep a mesh's own UVs when they are valid for baking, complete a partial layout, or unwrap.

A file whose UVs are partial (textured parts with their own UVs beside material-only parts without) keeps its
layout (:mod:`.partial`); one whose UVs cannot be baked into is unwrapped with xatlas (:mod:`.layout`), and the
report says why.
"""

from __future__ import annotations

import logging

from .. import LOGGER_NAME
from ..geometry import GTexMesh
from .layout import UnwrapOptions, UVError, check_existing_uvs, xatlas_unwrap

log = logging.getLogger(LOGGER_NAME)


def ensure_uvs(mesh: GTexMesh, mode: str = "keep", options: UnwrapOptions = UnwrapOptions()) -> tuple[GTexMesh, str]:
    """Apply the UV policy. ``mode`` "keep" keeps valid existing UVs (a partial layout completed,
    :func:`.uv_partial.complete_partial_uvs`), "xatlas" always unwraps, "textured" keeps them and paints only the
    parts that have UVs (:func:`.uv_partial.textured_parts_only`).

    Returns the mesh and a one-line report saying what was done and why.

    Raises:
        UVError: an unknown mode; for "textured", a mesh with no UVs, or UVs not valid for baking.
    """
    if mode not in ("keep", "xatlas", "textured"):
        raise UVError(f"UV mode must be 'keep', 'xatlas' or 'textured', got '{mode}'")
    from . import partial as uv_partial

    if mode == "textured":
        return uv_partial.textured_parts_only(mesh)
    if mode == "keep":
        if mesh.uvs is None and mesh.partial_uvs is not None:
            try:
                return uv_partial.complete_partial_uvs(mesh, options)
            except uv_partial.PartialLayoutError as exc:
                log.warning("%s: not keeping its partial UVs: %s; unwrapping with xatlas", mesh.source, exc)
                return xatlas_unwrap(mesh, options), f"unwrapped with xatlas because {exc}"
        check = check_existing_uvs(mesh)
        if check.valid:
            return mesh, f"kept the mesh's own UVs ({mesh.source})"
        log.warning("%s: not keeping its UVs: %s; unwrapping with xatlas", mesh.source, check.reason)
        report = f"unwrapped with xatlas because {check.reason}"
    else:
        report = "unwrapped with xatlas (mode: always)"
    return xatlas_unwrap(mesh, options), report
