"""Cameras, the rasterizer, R (views) and R^-1 (texels, merge, bake).

Cameras and everything drawn through them: orbit cameras and the paper's camera sets (``cameras``), the exact pure-
torch rasterizer (``raster``), R — views, depth hints, normals, textured renders (``views``) — and R⁻¹ — the texel
geometry, texels seen from a view, lifting images into texture space and the similarity-weighted merge and bake
(``texels``).
"""

from . import cameras, raster, texels, views
from .texels import (
    ALIGN_TEMPERATURE,
    BAKE_TEMPERATURE,
    LAYER_CACHE,
    TEXEL_CACHE,
    TexelGeometry,
    TexelPoints,
    TexelView,
    bake_views,
    instance_texel_points,
    instance_texel_view,
    inverse_render,
    lift_to_texels,
    merge_textures,
    rasterize_uv,
    sample_at,
    similarity_softmax,
    softmax_weights,
    texel_geometry,
    texel_view,
    texel_views,
)
from .views import (
    Camera,
    CameraSet,
    Fragments,
    RenderError,
    ViewGeometry,
    ViewMaps,
    depth_hint,
    geometry_device,
    interpolate,
    normal_map,
    rasterize,
    rasterize_view,
    render_geometry,
    render_texture,
    render_view_maps,
    sample_texture,
    shaded,
    view_geometry,
    visible_points,
)

__all__ = [
    "ALIGN_TEMPERATURE", "BAKE_TEMPERATURE", "Camera", "CameraSet", "Fragments", "LAYER_CACHE", "RenderError",
    "TEXEL_CACHE", "TexelGeometry", "TexelPoints", "TexelView", "ViewGeometry", "ViewMaps", "bake_views",
    "cameras", "depth_hint", "geometry_device", "instance_texel_points", "instance_texel_view", "interpolate",
    "inverse_render", "lift_to_texels", "merge_textures", "normal_map", "raster", "rasterize", "rasterize_uv",
    "rasterize_view", "render_geometry", "render_texture", "render_view_maps", "sample_at", "sample_texture", "shaded",
    "similarity_softmax", "softmax_weights", "texel_geometry", "texel_view", "texel_views", "texels",
    "view_geometry", "views", "visible_points",
]
