"""GTexCameraSet."""

from __future__ import annotations

from ..gtex_core import cameras as gcam
from ._checks import finite_numbers

_PRESETS = {
    "paper sampling (4 views)": "sampling",
    "paper inpainting (13 views)": "inpainting",
    "paper img2img (8 views)": "img2img",
}
_CUSTOM = "custom (lists below)"


class GTexCameraSet:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "preset": (list(_PRESETS) + [_CUSTOM], {
                    "tooltip": "The paper's camera sets (supplementary table, in order) or your own lists."}),
                "elevations": ("STRING", {"default": "0", "tooltip": "Custom: elevations in degrees, comma "
                                          "separated; one value applies to every azimuth. 90 = top."}),
                "azimuths": ("STRING", {"default": "0, 90, 180, 270", "tooltip": "Custom: azimuths in degrees, "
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

    def build(self, preset, elevations, azimuths, projection, fov, distance, ortho_scale, width, height):
        finite_numbers("GTexCameraSet", fov=fov, distance=distance, ortho_scale=ortho_scale)
        if preset == _CUSTOM:
            views = gcam.views_from_lists(gcam.parse_angle_list(elevations, "elevations"),
                                          gcam.parse_angle_list(azimuths, "azimuths"))
            name = "custom"
        elif preset in _PRESETS:
            name = _PRESETS[preset]
            views = gcam.preset_views(name)
        else:
            raise gcam.CameraError(f"preset must be one of {list(_PRESETS) + [_CUSTOM]}, got '{preset}'")
        cams = gcam.make_camera_set(views, int(width), int(height), projection, float(fov), float(distance),
                                    float(ortho_scale), name)
        listing = ", ".join(f"({c.elevation:g}, {c.azimuth:g})" for c in cams)
        return (cams, listing)
