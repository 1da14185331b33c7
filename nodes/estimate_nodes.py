"""GTexMaterialEstimate: per-view intrinsic decomposition (albedo without the light, roughness, metallic; or albedo
and shading) with Marigold's IID models through diffusers, loaded from ComfyUI's ``models/marigold`` folder."""

from __future__ import annotations

import os

import torch

from ..gtex_core.refine import intrinsics as gintrinsics
from ..gtex_core.support.model_work import ModelWork
from . import _host
from ._checks import NodeInputError, finite_values
from ._choices import Choices

NODE = "GTexMaterialEstimate"
#: The folder under ComfyUI's models directory (and extra_model_paths' ``marigold``) holding pipeline folders.
FOLDER = "marigold"
PRECISION = Choices(values=("auto", "fp32", "fp16", "bf16"),
                    help={"auto": "fp16 on a GPU, fp32 on the CPU", "fp32": "full precision",
                          "fp16": "half precision (GPU)", "bf16": "bfloat16"})
#: One loaded pipeline, kept between runs: (folder, dtype) -> pipeline.
_LOADED: dict = {}


def model_folders() -> list[str]:
    """The pipeline folders (a ``model_index.json`` inside) under every ``marigold`` models path, by name."""
    try:
        import folder_paths
    except ImportError:
        return []
    default = os.path.join(folder_paths.models_dir, FOLDER)
    if FOLDER not in folder_paths.folder_names_and_paths:
        folder_paths.folder_names_and_paths[FOLDER] = ([default], set())
    elif default not in folder_paths.folder_names_and_paths[FOLDER][0]:  # extra_model_paths.yaml named it first
        folder_paths.folder_names_and_paths[FOLDER][0].append(default)
    names = []
    for root in folder_paths.folder_names_and_paths[FOLDER][0]:
        if os.path.isdir(root):
            names += [d for d in sorted(os.listdir(root)) if os.path.isfile(os.path.join(root, d, "model_index.json"))]
    return list(dict.fromkeys(names))


def _folder_path(name: str) -> str:
    import folder_paths

    if name not in model_folders():
        raise NodeInputError(f"{NODE}: no model folder {name!r} in models/{FOLDER}; put a Marigold IID pipeline "
                             f"folder there (e.g. marigold-iid-appearance-v1-1, with its model_index.json)")
    for root in folder_paths.folder_names_and_paths[FOLDER][0]:
        path = os.path.join(root, os.path.basename(name))  # a listed name: one folder level, never a path
        if os.path.isfile(os.path.join(path, "model_index.json")):
            return path
    raise NodeInputError(f"{NODE}: model folder {name!r} disappeared")


def _pipeline(path: str, dtype: torch.dtype):
    try:
        from diffusers import MarigoldIntrinsicsPipeline
    except ImportError as exc:
        raise NodeInputError(f"{NODE} needs the diffusers package (>= 0.43), which is not installed: pip install "
                             f"'diffusers>=0.43' in ComfyUI's Python ({type(exc).__name__}: {exc})") from None
    key = (path, dtype)
    if key not in _LOADED:
        _LOADED.clear()  # one model at a time: the previous one's memory goes
        try:
            pipe = MarigoldIntrinsicsPipeline.from_pretrained(path, torch_dtype=dtype, local_files_only=True)
        except Exception as exc:  # diffusers raises many types for a folder it cannot read
            raise NodeInputError(f"{NODE}: {os.path.basename(path)} is not a Marigold intrinsics pipeline it can "
                                 f"load ({type(exc).__name__}: {exc})") from None
        pipe.set_progress_bar_config(disable=True)
        _LOADED[key] = pipe
    return _LOADED[key]


def _dtype(precision: str, device: torch.device) -> torch.dtype:
    if precision == "auto":
        return torch.float16 if device.type == "cuda" else torch.float32
    return {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}[precision]


class GTexMaterialEstimate:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "model": (model_folders(), {"tooltip": f"A Marigold IID pipeline folder in models/{FOLDER} "
                                                       "(appearance: albedo, roughness, metallic; lighting: "
                                                       "albedo, shading, residual)."}),
                "images": ("IMAGE", {"tooltip": "The views to decompose (e.g. Render Views' textured output)."}),
                "steps": ("INT", {"default": 0, "min": 0, "max": 100,
                                  "tooltip": "Denoising steps (0: the model's own default)."}),
                "ensemble": ("INT", {"default": 1, "min": 1, "max": 16,
                                     "tooltip": "Predictions averaged per view (more: steadier, slower)."}),
                "processing_resolution": ("INT", {"default": 0, "min": 0, "max": 4096, "step": 8,
                                                  "tooltip": "Longest side the model works at (0: its default); "
                                                             "the outputs have the images' size."}),
                "seed": ("INT", {"default": 0, "min": 0, "max": 2**31 - 1}),
                "precision": PRECISION.input("auto"),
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
        if images.ndim != 4 or images.shape[-1] < 3:
            raise NodeInputError(f"{NODE}: images must be an IMAGE batch (N, H, W, 3), got {tuple(images.shape)}")
        finite_values(NODE, "images", images, channels=True)
        path = _folder_path(str(model))
        import comfy.model_management as mm

        device = mm.get_torch_device()
        dtype = _dtype(PRECISION.resolve(precision, NODE, "precision"), device)
        pipe = _pipeline(path, dtype)
        work = ModelWork()

        def count(_module, args, kwargs):
            latent = args[0] if args else kwargs["sample"]
            work.add(int(latent.shape[0]), int(latent.shape[2]), int(latent.shape[3]))
            _host.check_interrupted()

        n = int(images.shape[0])
        hook = pipe.unet.register_forward_pre_hook(count, with_kwargs=True)
        try:
            pipe.to(device)
            generator = torch.Generator(device=device).manual_seed(int(seed))
            out = pipe(images[..., :3].permute(0, 3, 1, 2).to(device, dtype), num_inference_steps=int(steps) or None,
                       ensemble_size=int(ensemble), processing_resolution=int(processing_resolution) or None,
                       batch_size=n, generator=generator, output_type="pt")
        finally:
            hook.remove()
            pipe.to(mm.unet_offload_device())
            mm.soft_empty_cache()
        targets = gintrinsics.split_targets(out.prediction.cpu(), pipe.target_properties or {}, n)
        if "albedo" not in targets:
            raise NodeInputError(f"{NODE}: {model} predicts {sorted(targets)}, no albedo; pick an IID model")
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
