"""GTexCameraSet."""

from __future__ import annotations

from ..gtex_core.render import cameras as gcam
from ._checks import finite_numbers
from ._choices import Choices

NODE = "GTexCameraSet"
#: preset value -> the core's name of the paper's camera set (``custom``: the lists)
_PRESET_SETS = {"paper_sampling": "sampling", "paper_inpainting": "inpainting", "paper_img2img": "img2img"}
PRESETS = Choices(
    values=(*_PRESET_SETS, "custom"),
    legacy={"paper sampling (4 views)": "paper_sampling", "paper inpainting (13 views)": "paper_inpainting",
            "paper img2img (8 views)": "paper_img2img", "custom (lists below)": "custom"},
    help={"paper_sampling": "the 4 sampling views (elevation 0, azimuth 0, 90, 180, 270)",
          "paper_inpainting": "the 13 inpainting views (the top, 4 at elevation 0, 8 at 60)",
          "paper_img2img": "the 8 img2img views (elevation 0, every 45 degrees)",
          "custom": "the elevations and azimuths lists below"},
)


class GTexCameraSet:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "preset": PRESETS.input("paper_sampling", "The paper's camera sets (supplementary table, in "
                                                          "order) or your own lists."),
                "elevations": ("STRING", {"default": "0", "tooltip": "custom: elevations in degrees, comma "
                                          "separated; one value applies to every azimuth. 90 = top."}),
                "azimuths": ("STRING", {"default": "0, 90, 180, 270", "tooltip": "custom: azimuths in degrees, "
                                        "comma separated. 0 = front (+Z), 90 = +X side."}),
                "projection": (["perspective", "orthographic"], {"tooltip": "Camera model."}),
                "fov": ("FLOAT", {"default": 40.0, "min": 1.0, "max": 170.0, "step": 0.5,
                                  "tooltip": "Perspective field of view in degrees (smaller image side)."}),
                "distance": ("FLOAT", {"default": 0.0, "min": 0.0, "max": 100.0, "step": 0.05,
                                       "tooltip": "Camera distance in units of the mesh's bounding radius; "
                                                  "0 frames the mesh exactly."}),
                "ortho_scale": ("FLOAT", {"default": 1.1, "min": 0.1, "max": 10.0, "step": 0.05,
                                          "tooltip": "Orthographic: half height of the view in mesh radii."}),
                "width": ("INT", {"default": 512, "min": 64, "max": 4096, "step": 8,
                                  "tooltip": "View width in pixels (multiple of 8; 512 for SD1.5, 1024 SDXL)."}),
                "height": ("INT", {"default": 512, "min": 64, "max": 4096, "step": 8,
                                   "tooltip": "View height in pixels (multiple of 8)."}),
            }
        }

    RETURN_TYPES = ("GTEX_CAMERAS", "STRING")
    RETURN_NAMES = ("cameras", "views")
    OUTPUT_TOOLTIPS = ("The ordered camera set.", "The (elevation, azimuth) list, for reference.")
    FUNCTION = "build"
    CATEGORY = "GenesisTex/cameras"
    DESCRIPTION = "Orbit cameras around the normalised mesh."

    @classmethod
    def VALIDATE_INPUTS(cls, preset):
        # ComfyUI's contract: True, or a message shown on the node. Naming `preset` here makes the host leave its
        # list check to us, so labels saved by earlier versions still load.
        return PRESETS.validate(preset, "preset")

    def build(self, preset, elevations, azimuths, projection, fov, distance, ortho_scale, width, height):
        finite_numbers(NODE, fov=fov, distance=distance, ortho_scale=ortho_scale)
        preset = PRESETS.resolve(preset, NODE, "preset")
        if preset == "custom":
            views = gcam.views_from_lists(gcam.parse_angle_list(elevations, "elevations"),
                                          gcam.parse_angle_list(azimuths, "azimuths"))
            name = "custom"
        else:
            name = _PRESET_SETS[preset]
            views = gcam.preset_views(name)
        cams = gcam.make_camera_set(views, int(width), int(height), projection, float(fov), float(distance),
                                    float(ortho_scale), name)
        listing = ", ".join(f"({c.elevation:g}, {c.azimuth:g})" for c in cams)
        return (cams, listing)
