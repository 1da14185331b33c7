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


#: Share of covered texels that faces of one layer may still share for a mirrored or stacked layout to be kept
#: (a chart that folds onto itself a little: the Duck's body 1.1 %, at any resolution); such a texel is painted
#: from one of its points.
SHARED_RESIDUAL = 0.02


def _kept_with_shared_texels(mesh: GTexMesh, check) -> tuple[GTexMesh, str] | None:
    """``mesh`` with its mirrored or stacked charts in layers and the note, when the check refused its UVs only
    for charts that share texels and those fall into layers (:func:`.shared_texels.shared_texel_layers`)."""
    from .layout import OVERLAP_TOLERANCE
    from .shared_texels import shared_texel_layers

    if check.overlap_fraction <= OVERLAP_TOLERANCE:
        return None
    found = shared_texel_layers(mesh)
    if found is None or found.residual > SHARED_RESIDUAL:
        return None
    note = (f"kept the mesh's own UVs ({mesh.source}): {found.shared:.0%} of its covered texels are shared by "
            f"mirrored or stacked faces ({len(found.layers) + 1} layers); they get one colour from every side "
            + (f"({found.residual:.1%} overlap within a chart: painted from one side) " if found.residual > 1e-3
               else "") + "(mode 'xatlas' gives each its own texels)")
    log.info("%s: %s", mesh.source, note)
    return mesh.replace(shared_texel_layers=found.layers), note


def ensure_uvs(mesh: GTexMesh, mode: str = "keep", options: UnwrapOptions = UnwrapOptions()) -> tuple[GTexMesh, str]:
    """Apply the UV policy. ``mode`` "keep" keeps valid existing UVs (a partial layout completed,
    :func:`.uv_partial.complete_partial_uvs`; mirrored or stacked charts laid out in shared-texel layers,
    :mod:`.shared_texels`), "xatlas" always unwraps, "textured" keeps them and paints only the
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
        kept = _kept_with_shared_texels(mesh, check)
        if kept is not None:
            return kept
        log.warning("%s: not keeping its UVs: %s; unwrapping with xatlas", mesh.source, check.reason)
        report = f"unwrapped with xatlas because {check.reason}"
    else:
        report = "unwrapped with xatlas (mode: always)"
    return xatlas_unwrap(mesh, options), report
