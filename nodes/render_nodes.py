"""GTexRenderViews."""

from __future__ import annotations

from ..gtex_core import render as grender
from ..gtex_core.support import memory_estimate as gmem
from . import _host, _inputs
from ._checks import check_memory, finite_numbers, require_uvs, single_texture


class GTexRenderViews:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "Mesh to render."}),
                "cameras": _inputs.CAMERAS,
                "background": ("FLOAT", {"default": 1.0, "min": 0.0, "max": 1.0, "step": 0.01,
                                         "tooltip": "Grey level of the background in the textured render."}),
            },
            "optional": {
                "texture": ("IMAGE", {"tooltip": "Texture (1, T, T, 3) to render with the mesh's UVs. Without "
                                                 "it: the file's own texture, else grey shading."}),
            },
        }

    RETURN_TYPES = ("IMAGE", "IMAGE", "MASK", "IMAGE")
    RETURN_NAMES = ("depth", "normal", "mask", "textured")
    OUTPUT_TOOLTIPS = (
        "Depth hints for a depth ControlNet, one per view in camera order (near bright, background black).",
        "Camera-space normal maps in [0, 1].",
        "Foreground masks.",
        "Textured (or shaded) renderings.",
    )
    FUNCTION = "render"
    CATEGORY = "GenesisTex/render"
    DESCRIPTION = "Render depth hints, normals, masks and the textured mesh from every camera."

    def render(self, mesh, cameras, background, texture=None):
        finite_numbers("GTexRenderViews", background=background)
        tex = None if texture is None else single_texture(texture)
        if tex is not None:
            require_uvs(mesh, "GTexRenderViews", "rendering a texture")
        bar = _host.progress_bar(len(cameras))

        def on_view(i):
            bar.update_absolute(i + 1, len(cameras))
            _host.check_interrupted()

        side = max(cameras.width, cameras.height)
        check_memory("GTexRenderViews", f"rendering {len(cameras)} views of {cameras.width}x{cameras.height}",
                     lambda view_size=side: gmem.views_bytes(len(cameras), view_size, view_size),
                     (gmem.Setting("view_size", side, 64, label="the cameras' width/height"),))
        _host.check_interrupted()
        maps = grender.render_view_maps(mesh, cameras, tex, float(background), on_view)
        depth = maps.depth[..., None].expand(-1, -1, -1, 3).contiguous()
        return (depth, maps.normal.contiguous(), maps.mask, maps.color.contiguous())
