"""A stand-in for core ``Preview3D`` on hosts older than it, registered only where the host has none of its own.

ComfyUI added ``Preview3D`` in 2025; the March 2024 test host lacks it. The stand-in has the inputs and UI output of
v0.3.75's (the host the shipped workflows are generated on), so shipped workflows that end in Preview3D run there
unchanged and regenerate identically. It previews nothing: it only hands the GLB
path back as its UI output.
"""

from __future__ import annotations


class Preview3DStandIn:
    """Stand-in for core ``Preview3D`` on hosts older than it (ComfyUI added it in 2025; the March 2024 test host
    lacks it), with v0.3.75's inputs and UI output, so shipped workflows that end in Preview3D run there unchanged.
    Registered only when the host has no Preview3D of its own."""

    @classmethod
    def INPUT_TYPES(cls):
        return {"required": {"model_file": ("STRING", {"default": "", "multiline": False})},
                "optional": {"camera_info": ("LOAD3D_CAMERA", {}), "bg_image": ("IMAGE", {})}}

    RETURN_TYPES = ()
    OUTPUT_NODE = True
    FUNCTION = "process"
    CATEGORY = "3d"

    def process(self, model_file, camera_info=None, bg_image=None):
        return {"ui": {"result": [model_file, camera_info, None]}}  # no background image is written


def host_has_preview3d() -> bool:
    """Whether the host's own node table has ``Preview3D`` (builtins are loaded before custom node packages)."""
    try:
        import nodes as host_nodes  # ComfyUI's top-level nodes.py
    except ImportError:
        return False
    return "Preview3D" in host_nodes.NODE_CLASS_MAPPINGS


def register_preview3d_stand_in(class_mappings: dict, display_names: dict) -> None:
    """Add the stand-in to a package's mappings when the host has no ``Preview3D``."""
    if not host_has_preview3d():
        class_mappings["Preview3D"] = Preview3DStandIn
        display_names["Preview3D"] = "Preview 3D (GenesisTex stand-in for old hosts)"
