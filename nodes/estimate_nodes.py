"""GTexMaterialEstimate, GTexNormalEstimate: per-view material channels predicted by Marigold's models through
diffusers, loaded from ComfyUI's ``models/marigold`` folder: the intrinsic decomposition (albedo without the light,
roughness, metallic; or albedo and shading) and surface normals in each camera's frame."""

from __future__ import annotations

import torch

from ..gtex_core.refine import intrinsics as gintrinsics
from . import _marigold
from ._checks import NodeInputError, finite_values

#: The model folders the nodes' errors name as examples (Hugging Face prs-eth/<name>).
APPEARANCE_EXAMPLE = "marigold-iid-appearance-v1-1"
NORMALS_EXAMPLE = "marigold-normals-v1-1"


def _checked(node: str, images) -> None:
    if images.ndim != 4 or images.shape[-1] < 3:
        raise NodeInputError(f"{node}: images must be an IMAGE batch (N, H, W, 3), got {tuple(images.shape)}")
    finite_values(node, "images", images, channels=True)


class GTexMaterialEstimate:
    NODE = "GTexMaterialEstimate"

    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "model": (_marigold.model_folders(), {"tooltip": f"A Marigold IID pipeline folder in models/"
                                                                 f"{_marigold.FOLDER} (appearance: albedo, roughness, "
                                                                 "metallic; lighting: albedo, shading, residual)."}),
                **_marigold.common_inputs("decompose"),
            },
        }

    RETURN_TYPES = ("IMAGE", "IMAGE", "IMAGE", "STRING")
    RETURN_NAMES = ("albedo", "metallic_roughness", "shading", "info")
    OUTPUT_TOOLTIPS = ("Albedo per view (sRGB), the light taken out: bake it as the base colour.",
                       "Per view, glTF's packing: roughness in G, metallic in B (bake it as data).",
                       "Shading per view (the lighting model's; white for a model that gives none).",
                       "What the model predicted, and its model work.")
    FUNCTION = "estimate"
    CATEGORY = "GenesisTex/material"
    DESCRIPTION = "Per-view albedo, roughness and metallic (or shading) with Marigold's intrinsic decomposition."

    def estimate(self, model, images, steps, ensemble, processing_resolution, seed, precision):
        _checked(self.NODE, images)
        n = int(images.shape[0])
        pipe, prediction, work = _marigold.predict(self.NODE, model, "intrinsics", APPEARANCE_EXAMPLE, images, steps,
                                                   ensemble, processing_resolution, seed, precision)
        targets = gintrinsics.split_targets(prediction, pipe.target_properties or {}, n)
        if "albedo" not in targets:
            raise NodeInputError(f"{self.NODE}: {model} predicts {sorted(targets)}, no albedo; pick an IID model")
        albedo = targets["albedo"]
        shape = albedo.shape[:3]
        rough, metal = targets.get("roughness"), targets.get("metallicity")
        said = [f"{model}: {', '.join(sorted(targets))} for {n} view(s)"]
        if rough is None or metal is None:
            said.append("no roughness/metallic from this model: metallic_roughness holds glTF's defaults "
                        "(roughness 1, metallic 0)")
            rough = torch.ones(shape) if rough is None else rough
            metal = torch.zeros(shape) if metal is None else metal
        shading = targets.get("shading")
        if shading is None:
            said.append("no shading from this model: shading is white")
            shading = torch.ones(*shape, 3)
        packed = torch.stack([torch.zeros(shape), rough, metal], dim=-1)
        said.append(work.describe())
        return (albedo.contiguous(), packed.contiguous(), shading.contiguous(), "; ".join(said))


class GTexNormalEstimate:
    NODE = "GTexNormalEstimate"

    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "model": (_marigold.model_folders(), {"tooltip": f"A Marigold normals pipeline folder in models/"
                                                                 f"{_marigold.FOLDER} (e.g. {NORMALS_EXAMPLE})."}),
                **_marigold.common_inputs("estimate normals of"),
            },
        }

    RETURN_TYPES = ("IMAGE", "STRING")
    RETURN_NAMES = ("normals", "info")
    OUTPUT_TOOLTIPS = ("Unit normals per view in its camera's frame (x right, y up, z towards the camera), encoded "
                       "as 0.5 + 0.5 n: bake them with Bake Views' channel normal_camera.",
                       "What the model predicted, and its model work.")
    FUNCTION = "estimate"
    CATEGORY = "GenesisTex/material"
    DESCRIPTION = ("Per-view surface normals with Marigold's normals model: the detail a painted texture suggests, "
                   "for a tangent-space normal map.")

    def estimate(self, model, images, steps, ensemble, processing_resolution, seed, precision):
        _checked(self.NODE, images)
        n = int(images.shape[0])
        _, prediction, work = _marigold.predict(self.NODE, model, "normals", NORMALS_EXAMPLE, images, steps,
                                                ensemble, processing_resolution, seed, precision)
        normals = gintrinsics.camera_normals(prediction, n)
        return (normals, f"{model}: normals for {n} view(s); {work.describe()}")
