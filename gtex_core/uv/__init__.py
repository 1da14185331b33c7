"""Texture space: UV checks, xatlas atlas, the keep-or-unwrap policy, partial layouts, fill.

Texture space: keep-or-unwrap (checks of a file's UVs, the xatlas atlas with its cache, chart masks, gutter fill:
``layout``; the policy that chooses: ``policy``), partial layouts completed in the file's free space (``partial``),
one texture per object (``object_textures``) and the fill of texels no view saw (``fill``).
"""

from . import fill, layout, object_textures, partial, policy
from .layout import (
    MAX_XATLAS_FACES,
    OVERLAP_TOLERANCE,
    UNWRAP_CACHE,
    UnwrapOptions,
    UVCheck,
    UVError,
    chart_mask,
    check_existing_uvs,
    fill_gutters,
    generate_atlas,
    xatlas_unwrap,
)
from .policy import (
    ensure_uvs,
)

__all__ = [
    "MAX_XATLAS_FACES", "OVERLAP_TOLERANCE", "UNWRAP_CACHE", "UVCheck", "UVError", "UnwrapOptions",
    "chart_mask", "check_existing_uvs", "ensure_uvs", "fill", "fill_gutters", "generate_atlas", "layout",
    "object_textures", "partial", "policy", "xatlas_unwrap",
]
