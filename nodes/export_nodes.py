"""GTexExportGLB."""

from __future__ import annotations

import datetime

from ..gtex_core import export as gexport
from ..gtex_core import uv as guv
from ..gtex_core.diffusion import prefix_tokens as gtokens
from ..gtex_core.errors import GTexError
from ..gtex_core.uv import fill as gfill
from . import _host
from ._checks import NodeInputError, require_uvs, single_texture
from ._choices import Choices

# The nodes that paint texels from a camera set, and the stage name the export sidecar records for each.
PAINTING_STAGES = {"GTexTextureSpaceSampler": "sampling", "GTexRefInpaint": "inpainting"}


def _upstream(prompt: dict, node_id) -> list[str]:
    """Ids of every node the node ``node_id`` depends on, nearest first (all nodes when it is unknown)."""
    if node_id is None or str(node_id) not in prompt:
        return list(prompt)
    seen, order, todo = {str(node_id)}, [], [str(node_id)]
    while todo:
        for value in (prompt.get(todo.pop(0), {}).get("inputs") or {}).values():
            if isinstance(value, list) and len(value) == 2 and str(value[0]) in prompt and str(value[0]) not in seen:
                seen.add(str(value[0]))
                order.append(str(value[0]))
                todo.append(str(value[0]))
    return order


def painting_cameras(prompt, node_id=None) -> list:
    """(stage, camera set) of the sampler and inpainting nodes upstream of ``node_id`` in the API ``prompt``,
    sampling first, built by GTexCameraSet as the graph did. Empty when they cannot be told for sure (a camera
    set that does not come straight from a GTexCameraSet with plain values, no sampler): the sidecar then records
    none and a report falls back to reading the workflow."""
    if not isinstance(prompt, dict):
        return []
    from .camera_nodes import GTexCameraSet

    out = []
    for nid in reversed(_upstream(prompt, node_id)):  # graph order: the sampler before the refinement
        node = prompt[nid]
        stage = PAINTING_STAGES.get(node.get("class_type"))
        if stage is None:
            continue
        link = (node.get("inputs") or {}).get("cameras")
        src = prompt.get(str(link[0])) if isinstance(link, list) and link else None
        if not src or src.get("class_type") != "GTexCameraSet":
            return []
        try:
            cams = GTexCameraSet().build(**src["inputs"])[0]
        except Exception:  # linked widget values, inputs of another plugin version: not known for sure
            return []
        view_size = (node.get("inputs") or {}).get("view_size", 0)
        if not isinstance(view_size, int):
            return []
        out.append((stage, cams.resized(view_size, view_size) if view_size else cams))
    if not any(stage == "sampling" for stage, _ in out):
        return []
    return sorted(out, key=lambda sc: sc[0] != "sampling")


def provenance(prompt, extra_pnginfo) -> dict[str, str]:
    """What core SaveGLB / SaveImage record: the API prompt and each EXTRA_PNGINFO entry (the UI workflow), as
    JSON strings."""
    import json

    out = {}
    if prompt is not None:
        out["prompt"] = json.dumps(prompt)
    for key, value in (extra_pnginfo or {}).items():
        out[str(key)] = json.dumps(value)
    return out


TEXTURES = Choices(
    values=("atlas", "per_object"),
    legacy={"one atlas": "atlas", "one per object": "per_object"},
    help={"atlas": "one texture atlas shared by all objects (as painted)",
          "per_object": "one material and texture per object, each laid out in UVs of its own at the texel density "
                        "it had in the atlas (instances sharing texels share it)"},
)


KEEP_RIG = Choices(
    values=("strict", "allow_loss"),
    help={"strict": "refuse an export that would drop part of your glTF (skins, animations, morph targets, cameras, "
                    "other maps, extensions): it names what and how to keep it",
          "allow_loss": "write a file rebuilt from the mesh where the texture cannot go back into yours; the "
                        "report and the log list exactly what it drops"},
)


class GTexExportGLB:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "Mesh with UVs (from GTexUVUnwrap)."}),
                "texture": ("IMAGE", {"tooltip": "Texture (1, T, T, 3) laid out in the mesh's UVs."}),
                "filename_prefix": ("STRING", {"default": "GenesisTex/mesh",
                                               "tooltip": "Path under ComfyUI's output folder; a counter is "
                                                          "appended and existing files are never overwritten. "
                                                          "Tokens: %date:yyyy-MM-dd%, %year% ... %second%, "
                                                          "%width%, %height%, %Node name.widget%."}),
                "fill_gutters": ("BOOLEAN", {"default": True,
                                             "tooltip": "Extend chart colours into the gaps between charts so "
                                                        "filtering shows no seams."}),
                "also_obj": ("BOOLEAN", {"default": False,
                                         "tooltip": "Also write OBJ + MTL + PNG next to the GLB (and the maps' PNGs, "
                                                    "named by the MTL)."}),
                "save_metadata": ("BOOLEAN", {"default": True,
                                              "tooltip": "Write the prompt and the workflow into the GLB (asset."
                                                         "extras, like core SaveGLB), so dropping it on the "
                                                         "canvas restores the graph and seed. ComfyUI's "
                                                         "--disable-metadata turns it off too."}),
            },
            "optional": {
                "coverage": ("MASK", {"tooltip": "Painted texels (1, T, T) of the texture. When connected, chart "
                                                 "texels outside it take the colour of the painted surface near "
                                                 "them instead of staying as they are (e.g. black)."}),
                "textures": TEXTURES.input("atlas", "For a file of several objects (the OBJ keeps the atlas)."),
                "keep_rig": KEEP_RIG.input("strict", "When the mesh came from a glTF: what to do when the export "
                                                     "cannot write the texture back into it."),
                "metallic_roughness": ("IMAGE", {"tooltip": "glTF's packing in the mesh's UVs: roughness in G, "
                                                            "metallic in B (e.g. Bake Views of an estimator's "
                                                            "channels); with occlusion, that goes into R."}),
                "normal": ("IMAGE", {"tooltip": "A tangent-space normal map in the mesh's UVs (glTF's convention: "
                                                "+Y up, 0.5 + 0.5 n)."}),
                "occlusion": ("IMAGE", {"tooltip": "Ambient occlusion in the mesh's UVs (R; 1 = unoccluded)."}),
                "emissive": ("IMAGE", {"tooltip": "Emitted colour (sRGB) in the mesh's UVs."}),
            },
            "hidden": {"prompt": "PROMPT", "extra_pnginfo": "EXTRA_PNGINFO", "unique_id": "UNIQUE_ID"},
        }

    RETURN_TYPES = ("STRING", "STRING")
    RETURN_NAMES = ("glb_path", "report")
    OUTPUT_TOOLTIPS = ("GLB path relative to the output folder (connect to core Preview3D's model_file).",
                       "What the export did with your file: written back (which materials, at what sizes), or "
                       "rebuilt from the mesh and exactly what that dropped.")
    OUTPUT_NODE = True
    FUNCTION = "export"
    CATEGORY = "GenesisTex/export"
    DESCRIPTION = ("Write the textured mesh as GLB in its original units, with a small <name>.genesistex.json "
                   "beside it recording the painting cameras (for quality reports).")

    @classmethod
    def VALIDATE_INPUTS(cls, filename_prefix, textures=None):
        checked = TEXTURES.validate(textures, "textures")  # labels of earlier versions load too
        if checked is not True:
            return checked
        # At validation, before the sampler runs: a bad name would otherwise fail after the whole pipeline.
        # Widget tokens are checked for form only (their values come with the prompt); a linked prefix is None.
        # The whole path counts too (under the output folder, when the host tells it): twenty 250-byte folders pass
        # the per-name check and used to fail with a raw OSError after the pipeline, leaving empty folders.
        if not isinstance(filename_prefix, str):
            return True
        try:
            output_dir = _host.output_directory()
        except Exception:  # no host here (a script calling the node): the prefix alone is checked
            output_dir = None
        try:
            gexport.validate_prefix(gtokens.expand_prefix(filename_prefix, datetime.datetime.now(), 1, 1), output_dir)
        except GTexError as exc:
            return str(exc)
        return True

    def export(self, mesh, texture, filename_prefix, fill_gutters, also_obj, save_metadata=True, coverage=None,
               textures="atlas", keep_rig="strict", metallic_roughness=None, normal=None, occlusion=None,
               emissive=None, prompt=None, extra_pnginfo=None, unique_id=None):
        textures = TEXTURES.resolve(textures, "GTexExportGLB", "textures")
        keep_rig = KEEP_RIG.resolve(keep_rig, "GTexExportGLB", "keep_rig")
        tex = single_texture(texture)
        workflow = extra_pnginfo.get("workflow") if isinstance(extra_pnginfo, dict) else None
        filename_prefix = gtokens.expand_prefix(filename_prefix, datetime.datetime.now(), int(tex.shape[1]),
                                                int(tex.shape[0]), gtokens.prompt_widget_lookup(prompt, workflow))
        gexport.validate_prefix(filename_prefix, _host.output_directory())  # before any work
        require_uvs(mesh, "GTexExportGLB", "export")
        given = {"metallic_roughness": metallic_roughness, "normal": normal, "occlusion": occlusion,
                 "emissive": emissive}
        maps = {k: single_texture(v, k, "GTexExportGLB") for k, v in given.items() if v is not None}
        if coverage is not None:
            if coverage.ndim != 3 or coverage.shape[0] != 1 or tuple(coverage.shape[1:]) != tuple(tex.shape[:2]):
                raise NodeInputError(f"GTexExportGLB: coverage must be a MASK of shape (1, {tex.shape[0]}, "
                                     f"{tex.shape[1]}) like the texture, got {tuple(coverage.shape)}")
            tex = gfill.fill_unpainted(mesh, tex, coverage[0] > 0.5, gutters=False)
        if fill_gutters:
            charts = guv.chart_mask(mesh, tex.shape[0], tex.shape[1])
            tex = guv.fill_gutters(tex, charts)
            maps = {k: guv.fill_gutters(v, charts if v.shape[:2] == tex.shape[:2] else
                                        guv.chart_mask(mesh, v.shape[0], v.shape[1])) for k, v in maps.items()}
        formats = ("glb", "obj") if also_obj else ("glb",)
        sidecar = gexport.sidecar_data(tuple(tex.shape[:2]), painting_cameras(prompt, unique_id))
        metadata = provenance(prompt, extra_pnginfo) if save_metadata and not _host.metadata_disabled() else None
        result = gexport.export_mesh(mesh, tex, _host.output_directory(), filename_prefix, formats, sidecar,
                                     metadata, per_object=textures == "per_object",
                                     allow_loss=keep_rig == "allow_loss", maps=maps)
        glb = result.relative[0]
        ui = [{"filename": result.filenames[0], "subfolder": result.subfolder, "type": "output"}]
        return {"ui": {"3d": ui, "text": [result.report]}, "result": (glb, result.report)}
