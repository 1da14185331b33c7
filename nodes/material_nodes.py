"""Material channels in texture space: GTexBakeViews (any per-view images merged into the mesh's UVs the way the
sampler bakes its views: albedo, roughness, metallic, normals, emissive, masks)."""

from __future__ import annotations

from ..gtex_core.refine import channels as gchannels
from ._checks import NodeInputError, finite_values, require_uvs
from ._choices import Choices

NODE = "GTexBakeViews"

CHANNEL = Choices(
    values=gchannels.KINDS,
    help={"colour": "colours as ComfyUI holds them (sRGB): albedo, base colour, emissive; merged in linear light",
          "data": "values used as they are (roughness, metallic, occlusion, masks): never colour-managed",
          "normal_camera": "normals in each camera's frame, encoded 0.5 + 0.5 n (x right, y up, z towards the "
                           "camera: what normal estimators predict); merged in the world frame and given back as "
                           "a tangent-space normal map (Export GLB's normal input, which writes its TANGENT frame)",
          "normal_world": "normals in the mesh's world frame, encoded 0.5 + 0.5 n; given back as a tangent-space "
                          "normal map too"},
)


class GTexBakeViews:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "The mesh with UVs the views show."}),
                "cameras": ("GTEX_CAMERAS", {"tooltip": "The camera set the images were made from: one image per "
                                                        "camera, in its order."}),
                "images": ("IMAGE", {"tooltip": "A batch of N per-view images (N = the camera set's views), any "
                                                "size: another node's renders, a multi-view generator's views, an "
                                                "estimator's channel."}),
                "channel": CHANNEL.input("colour", "What the images hold (decides how they are merged)."),
                "texture_size": ("INT", {"default": 1024, "min": 64, "max": 8192, "step": 8,
                                         "tooltip": "Side of the texture (the painted texture's, so the maps "
                                                    "line up)."}),
                "fill_unseen": ("BOOLEAN", {"default": True,
                                            "tooltip": "Give the texels no view saw the value of the surface near "
                                                       "them, as every painting stage does (off: they stay 0)."}),
            },
            "optional": {
                "masks": ("MASK", {"tooltip": "N per-view masks (1 = the image holds a value there), e.g. an "
                                              "estimator's confidence; texels a view's mask leaves out take the "
                                              "other views' values."}),
            },
        }

    RETURN_TYPES = ("IMAGE", "MASK")
    RETURN_NAMES = ("texture", "coverage")
    OUTPUT_TOOLTIPS = ("The channel as a texture (1, T, T, 3) in the mesh's UVs (connect to Export GLB's maps).",
                       "Texels (1, T, T) some view saw (1) and filled ones (0).")
    FUNCTION = "bake"
    CATEGORY = "GenesisTex/material"
    DESCRIPTION = ("Bake any per-view images into texture space with the sampler's merge: the most direct view "
                   "wins, edge-on views fall off, mirrored texels and instances seen from every side.")

    def bake(self, mesh, cameras, images, channel, texture_size, fill_unseen=True, masks=None):
        require_uvs(mesh, NODE, "baking views")
        if images.ndim != 4 or images.shape[0] != len(cameras):
            raise NodeInputError(f"{NODE}: images holds {images.shape[0] if images.ndim == 4 else '?'} image(s) of "
                                 f"shape {tuple(images.shape[1:])}, the camera set {len(cameras)} views; give one "
                                 "image per camera, in the camera set's order")
        finite_values(NODE, "images", images, channels=True)
        if masks is not None:
            finite_values(NODE, "masks", masks)
            if masks.ndim == 2:
                masks = masks[None]
            if masks.shape[0] == 1 and len(cameras) > 1:
                masks = masks.expand(len(cameras), -1, -1)
            if tuple(masks.shape) != tuple(images.shape[:3]):
                raise NodeInputError(f"{NODE}: masks has shape {tuple(masks.shape)}; it needs one mask per image "
                                     f"of the images' size {tuple(images.shape[:3])}")
        kind = CHANNEL.resolve(channel, NODE, "channel")
        texture, coverage = gchannels.bake_channel(mesh, cameras, images[..., :3], int(texture_size), kind, masks,
                                                   fill=bool(fill_unseen))
        return (texture[None].contiguous(), coverage[None].float())
