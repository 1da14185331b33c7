"""GTexLoadMesh, GTexUVUnwrap and GTexToCoreMesh (core MESH in and out)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ..gtex_core import geometry as gmesh
from ..gtex_core import loading as gloading
from ..gtex_core import uv as guv
from ..gtex_core.errors import GTexError
from ..gtex_core.loading.files import companion_files
from . import _host
from ._checks import require_uvs, single_texture
from ._choices import Choices
from ._core_mesh import comfy_mesh_fields, mesh_from_comfy

#: mode value -> the core's rule (gtex_core.uv.ensure_uvs)
_UV_RULES = {"keep_if_valid": "keep", "xatlas": "xatlas", "textured_only": "textured"}
UV_MODES = Choices(
    values=tuple(_UV_RULES),
    legacy={"keep existing if valid": "keep_if_valid", "always xatlas": "xatlas"},
    help={"keep_if_valid": "keep the file's UVs when they can be baked into (one UV space: one geometry, or "
                           "objects sharing one texture; all in [0,1], no overlapping charts), otherwise unwrap "
                           "with xatlas; where only some parts have UVs, those keep theirs and the others get "
                           "charts in the layout's free space",
          "xatlas": "always unwrap with xatlas",
          "textured_only": "keep the file's UVs and paint only the parts that have them; parts without UVs "
                           "(glass, trim: material-only) are left as the glTF has them"},
)


def list_input_meshes() -> list[str]:
    """Mesh files in ComfyUI's input folder and its subfolders (e.g. input/3d), as relative paths; links that
    point outside the folder are left out (picking one would only be refused)."""
    root = _host.input_directory()
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if not d.startswith(".")]
        for f in filenames:
            full = os.path.join(dirpath, f)
            if os.path.splitext(f)[1].lower() in gloading.SUPPORTED_EXTENSIONS and _host.is_inside(root, full):
                found.append(os.path.relpath(full, root).replace(os.sep, "/"))
    return sorted(found)


def resolve_input_mesh(mesh_file: str) -> str:
    """Absolute path of a mesh inside the input folder; refuses anything outside it."""
    if not mesh_file:
        raise gmesh.MeshError("mesh_file is empty: upload a mesh (OBJ, PLY, STL, GLB, glTF) or pick one.")
    path = _host.annotated_input_path(mesh_file)
    if not _host.is_inside(_host.input_directory(), path):
        raise gmesh.MeshError(
            f"mesh_file '{mesh_file}' points outside ComfyUI's input folder ({_host.input_directory()}); "
            "copy the mesh into the input folder (or input/3d) and pick it from the list."
        )
    return path


class GTexLoadMesh:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh_file": (list_input_meshes(), {
                    "file_upload": True,
                    "tooltip": "Mesh in ComfyUI's input folder (or input/3d): OBJ (+MTL, textures), PLY, STL, "
                               "OFF, GLB or glTF. Scenes (glTF nodes, OBJ objects and groups) are flattened with their "
                               "node transforms; the export gives back the same objects.",
                }),
            },
            "optional": {
                "mesh": ("MESH", {"tooltip": "A core MESH (e.g. from a 3D generation node); used instead of "
                                             "mesh_file when connected. Its UVs and texture are kept where the "
                                             "host's MESH carries them."}),
            },
        }

    RETURN_TYPES = ("GTEX_MESH", "STRING")
    RETURN_NAMES = ("mesh", "info")
    OUTPUT_TOOLTIPS = ("The validated mesh, normalised for rendering (units restored on export).",
                       "What was loaded and what validation changed.")
    FUNCTION = "load"
    CATEGORY = "GenesisTex/mesh"
    DESCRIPTION = "Load and validate a triangle mesh for texturing."

    def load(self, mesh_file, mesh=None):
        if mesh is not None:
            m = mesh_from_comfy(mesh)
        else:
            m = gloading.load_mesh(resolve_input_mesh(mesh_file))
        info = m.describe() + "".join(f"\n- {n}" for n in m.notes)
        return (m, info)

    @classmethod
    def IS_CHANGED(cls, mesh_file, mesh=None):
        # The files the mesh names count too: editing its MTL, texture or .bin must reload it.
        try:
            path = Path(resolve_input_mesh(mesh_file))
            digest = hashlib.sha256()
            for f in [path, *companion_files(path)[0]]:
                digest.update(f.name.encode() + b"\0" + f.read_bytes())
            return digest.hexdigest()
        except (OSError, GTexError):
            return mesh_file

    @classmethod
    def VALIDATE_INPUTS(cls, mesh_file, input_types=None):
        # ComfyUI's contract: True, or a message shown on the node. ``input_types`` (the types of linked inputs,
        # on hosts that pass it) tells a connected MESH, which makes mesh_file unused: nothing to check then.
        if input_types and "mesh" in input_types:
            if input_types["mesh"] not in ("MESH", "*"):
                return f"mesh: expected a MESH, got {input_types['mesh']}"
            return True
        try:
            path = resolve_input_mesh(mesh_file)
        except gmesh.MeshError as exc:
            return str(exc)
        if not os.path.isfile(path):
            return f"mesh file not found: {mesh_file} (looked in {_host.input_directory()})"
        return True


class GTexUVUnwrap:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "Mesh from GTexLoadMesh."}),
                "mode": UV_MODES.input("keep_if_valid", "Which UVs the mesh gets."),
                "texture_size": ("INT", {"default": 1024, "min": 64, "max": 8192, "step": 64,
                                         "tooltip": "Texture size the padding is measured in; use the texture "
                                                    "size you will bake at."}),
                "padding": ("INT", {"default": 4, "min": 0, "max": 64,
                                    "tooltip": "Gap between charts in texels of the final texture."}),
                "resolution": ("INT", {"default": 0, "min": 0, "max": 8192, "step": 64,
                                       "tooltip": "xatlas packing resolution; 0 = texture_size."}),
                "brute_force": ("BOOLEAN", {"default": False,
                                            "tooltip": "Slower, tighter chart packing."}),
                "chart_iterations": ("INT", {"default": 1, "min": 1, "max": 10,
                                             "tooltip": "xatlas chart-growing iterations (more = better charts, "
                                                        "slower)."}),
            }
        }

    RETURN_TYPES = ("GTEX_MESH", "STRING")
    RETURN_NAMES = ("mesh", "report")
    OUTPUT_TOOLTIPS = ("The mesh with a UV layout valid for baking.", "Which UVs were used and why.")
    FUNCTION = "unwrap"
    CATEGORY = "GenesisTex/mesh"
    DESCRIPTION = "Give the mesh a single UV atlas that textures can be baked into (cached per geometry)."

    @classmethod
    def VALIDATE_INPUTS(cls, mode):
        return UV_MODES.validate(mode, "mode")  # labels of earlier versions load too

    def unwrap(self, mesh, mode, texture_size, padding, resolution, brute_force, chart_iterations):
        rule = _UV_RULES[UV_MODES.resolve(mode, "GTexUVUnwrap", "mode")]
        options = guv.UnwrapOptions(int(texture_size), int(padding), int(resolution), bool(brute_force),
                                    int(chart_iterations))
        out, report = guv.ensure_uvs(mesh, rule, options)
        return (out, report)


class GTexToCoreMesh:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "Mesh from GTexLoadMesh / GTexUVUnwrap."}),
            },
            "optional": {
                "texture": ("IMAGE", {"tooltip": "Texture (1, T, T, 3) in the mesh's UVs (e.g. the sampler's or "
                                                 "a refiner's); without it the mesh's own texture, if any."}),
            },
        }

    RETURN_TYPES = ("MESH", "STRING")
    RETURN_NAMES = ("mesh", "info")
    OUTPUT_TOOLTIPS = ("A core MESH in the mesh's original units, with UVs (glTF convention) and the texture "
                       "on hosts whose MESH carries them: connect core SaveGLB or other 3D nodes.",
                       "What the MESH holds.")
    FUNCTION = "convert"
    CATEGORY = "GenesisTex/mesh"
    DESCRIPTION = "Hand a GenesisTex mesh (and its texture) to core 3D nodes as a MESH."

    def convert(self, mesh, texture=None):
        tex = None
        if texture is not None:
            tex = single_texture(texture)
            require_uvs(mesh, "GTexToCoreMesh", "a texture on the MESH")
        fields = comfy_mesh_fields(mesh, tex)
        out = _host.make_core_mesh(fields)
        parts = [f"{mesh.num_vertices} vertices", f"{mesh.num_faces} faces"]
        if "uvs" in fields:
            parts.append("UVs")
        if "texture" in fields:
            h, w = fields["texture"].shape[1:3]
            parts.append(f"{w}x{h} texture")
        return (out, f"{type(out).__module__}.{type(out).__name__}: " + ", ".join(parts))
