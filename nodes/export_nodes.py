"""GTexExportGLB."""

from __future__ import annotations

from ..gtex_core import export as gexport
from ..gtex_core import uv as guv
from . import _host
from .render_nodes import single_texture


class GTexExportGLB:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "Mesh with UVs (from GTexUVUnwrap)."}),
                "texture": ("IMAGE", {"tooltip": "Texture (1, T, T, 3) laid out in the mesh's UVs."}),
                "filename_prefix": ("STRING", {"default": "GenesisTex/mesh",
                                               "tooltip": "Path under ComfyUI's output folder; a counter is "
                                                          "appended and existing files are never overwritten."}),
                "fill_gutters": ("BOOLEAN", {"default": True,
                                             "tooltip": "Extend chart colours into the gaps between charts so "
                                                        "filtering shows no seams."}),
                "also_obj": ("BOOLEAN", {"default": False,
                                         "tooltip": "Also write OBJ + MTL + PNG next to the GLB."}),
            }
        }

    RETURN_TYPES = ("STRING",)
    RETURN_NAMES = ("glb_path",)
    OUTPUT_TOOLTIPS = ("GLB path relative to the output folder (connect to core Preview3D's model_file).",)
    OUTPUT_NODE = True
    FUNCTION = "export"
    CATEGORY = "GenesisTex/export"
    DESCRIPTION = "Write the textured mesh as GLB in its original units."

    def export(self, mesh, texture, filename_prefix, fill_gutters, also_obj):
        gexport.validate_prefix(filename_prefix)  # before any work
        tex = single_texture(texture)
        if mesh.uvs is None:
            raise gexport.ExportError(f"{mesh.source} has no UVs; connect it through GTexUVUnwrap before export.")
        if fill_gutters:
            charts = guv.chart_mask(mesh, tex.shape[0], tex.shape[1])
            tex = guv.fill_gutters(tex, charts)
        formats = ("glb", "obj") if also_obj else ("glb",)
        result = gexport.export_mesh(mesh, tex, _host.output_directory(), filename_prefix, formats)
        glb = result.relative[0]
        ui = [{"filename": result.filenames[0], "subfolder": result.subfolder, "type": "output"}]
        return {"ui": {"3d": ui}, "result": (glb,)}
