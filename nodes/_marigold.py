"""Marigold pipelines for the estimate nodes: the folders in ComfyUI's ``models/marigold`` (and extra_model_paths'
``marigold``), loaded through diffusers (a dependency of these nodes only), run on the host's device with the model
work counted and the host's Cancel honoured."""

from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import torch

from ..gtex_core.support.model_work import ModelWork
from . import _host
from ._checks import NodeInputError
from ._choices import Choices

#: The folder under ComfyUI's models directory holding pipeline folders.
FOLDER = "marigold"
#: What each estimate node loads: the diffusers class a folder's model_index.json must name.
PIPELINES = {"intrinsics": "MarigoldIntrinsicsPipeline", "normals": "MarigoldNormalsPipeline"}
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


def folder_path(node: str, name: str, example: str) -> str:
    """The folder of the listed model ``name`` (one folder level, never a path from outside)."""
    import folder_paths

    if name not in model_folders():
        raise NodeInputError(f"{node}: no model folder {name!r} in models/{FOLDER}; put a Marigold pipeline folder "
                             f"there (e.g. {example}, with its model_index.json)")
    for root in folder_paths.folder_names_and_paths[FOLDER][0]:
        path = os.path.join(root, os.path.basename(name))
        if os.path.isfile(os.path.join(path, "model_index.json")):
            return path
    raise NodeInputError(f"{node}: model folder {name!r} disappeared")


def _class_name(path: str) -> str:
    try:
        return str(json.loads(Path(path, "model_index.json").read_text(encoding="utf-8"))["_class_name"])
    except (OSError, ValueError, KeyError, TypeError):
        return ""


def pipeline(node: str, path: str, kind: str, dtype: torch.dtype):
    """The diffusers pipeline of ``kind`` (:data:`PIPELINES`) in ``path``, loaded once and kept (one at a time)."""
    wanted = PIPELINES[kind]
    try:
        import diffusers
    except ImportError as exc:
        raise NodeInputError(f"{node} needs the diffusers package (>= 0.43), which is not installed: pip install "
                             f"'diffusers>=0.43' in ComfyUI's Python ({type(exc).__name__}: {exc})") from None
    found = _class_name(path)
    if found and found != wanted:  # e.g. a normals folder picked in Material Estimate, or a v0 MarigoldPipeline
        other = [n for n, c in PIPELINES.items() if c == found]
        hint = f"; it is a {other[0]} model: use it in the {other[0]} node" if other else ""
        raise NodeInputError(f"{node}: {os.path.basename(path)} is a {found}, not a {wanted}{hint}")
    key = (path, dtype)
    if key not in _LOADED:
        _LOADED.clear()  # one model at a time: the previous one's memory goes
        cls = getattr(diffusers, wanted, None)
        if cls is None:
            raise NodeInputError(f"{node}: this diffusers ({diffusers.__version__}) has no {wanted}; pip install "
                                 "'diffusers>=0.43'")
        try:
            # without accelerate diffusers loads the plain way anyway; asked so, it does not warn about it
            fast = importlib.util.find_spec("accelerate") is not None
            pipe = cls.from_pretrained(path, dtype=dtype, local_files_only=True, low_cpu_mem_usage=fast)
        except Exception as exc:  # diffusers raises many types for a folder it cannot read
            raise NodeInputError(f"{node}: {os.path.basename(path)} is not a {wanted} it can load "
                                 f"({type(exc).__name__}: {exc})") from None
        pipe.set_progress_bar_config(disable=True)
        _LOADED[key] = pipe
    return _LOADED[key]


def dtype_for(precision: str, device: torch.device) -> torch.dtype:
    if precision == "auto":
        return torch.float16 if device.type == "cuda" else torch.float32
    return {"fp32": torch.float32, "fp16": torch.float16, "bf16": torch.bfloat16}[precision]


def predict(node: str, model: str, kind: str, example: str, images: torch.Tensor, steps: int, ensemble: int,
            processing_resolution: int, seed: int, precision: str):
    """Run the pipeline of ``model`` on ``images`` (N, H, W, 3) on the host's device and give it back to the
    offload device. Returns the pipeline, its ``output_type="pt"`` prediction on the CPU and the model work."""
    import comfy.model_management as mm

    path = folder_path(node, str(model), example)
    device = mm.get_torch_device()
    dtype = dtype_for(PRECISION.resolve(precision, node, "precision"), device)
    pipe = pipeline(node, path, kind, dtype)
    work = ModelWork()

    def count(_module, args, kwargs):
        latent = args[0] if args else kwargs["sample"]
        work.add(int(latent.shape[0]), int(latent.shape[2]), int(latent.shape[3]))
        _host.check_interrupted()

    hook = pipe.unet.register_forward_pre_hook(count, with_kwargs=True)
    try:
        pipe.to(device)
        generator = torch.Generator(device=device).manual_seed(int(seed))
        out = pipe(images[..., :3].permute(0, 3, 1, 2).to(device, dtype), num_inference_steps=int(steps) or None,
                   ensemble_size=int(ensemble), processing_resolution=int(processing_resolution) or None,
                   batch_size=int(images.shape[0]), generator=generator, output_type="pt")
    finally:
        hook.remove()
        pipe.to(mm.unet_offload_device())
        mm.soft_empty_cache()
    return pipe, out.prediction.float().cpu(), work


def common_inputs(what: str) -> dict:
    """The inputs both estimate nodes take after ``model``."""
    return {
        "images": ("IMAGE", {"tooltip": f"The views to {what} (e.g. Render Views' textured output)."}),
        "steps": ("INT", {"default": 0, "min": 0, "max": 100,
                          "tooltip": "Denoising steps (0: the model's own default)."}),
        "ensemble": ("INT", {"default": 1, "min": 1, "max": 16,
                             "tooltip": "Predictions averaged per view (more: steadier, slower)."}),
        "processing_resolution": ("INT", {"default": 0, "min": 0, "max": 4096, "step": 8,
                                          "tooltip": "Longest side the model works at (0: its default); the "
                                                     "outputs have the images' size."}),
        "seed": ("INT", {"default": 0, "min": 0, "max": 2**31 - 1}),
        "precision": PRECISION.input("auto"),
    }
