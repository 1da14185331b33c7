"""Quality reports: run the pipeline over (mesh, prompt) items, measure, and write pictures and a metric table.

    oracle:  every item textured by :mod:`gtex_core.evaluation.oracle`'s pipeline (no ComfyUI, no weights)
    models:  every item textured by a workflow in a ComfyUI installation (the user's checkpoint and depth
             ControlNet, or the tiny random-weight models), plus the paper's reference images (Sec. 4.3) from the
             same checkpoint + ControlNet, depth maps and prompt, background white

This module is the part that drives ComfyUI (the models mode: the texture runs, the reference-image graph);
measuring, the item files and the report itself are :mod:`gtex_core.evaluation.report`'s, which documents the
files each item folder receives. The coverage of a workflow's texture comes from the cameras its export recorded
beside the GLB (``<stem>.genesistex.json``, :func:`gtex_core.evaluation.report.export_painting_cameras`); for GLBs
without that sidecar the workflow is read again for the camera sets of its sampler and inpainting nodes.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import torch

from ...gtex_core import loading as gloading
from ...gtex_core.evaluation import inception as ginc
from ...gtex_core.evaluation import oracle
from ...gtex_core.evaluation import report as erep
from ...gtex_core.render import cameras as gcam
from ..errors import RunError
from ..workflows import Overrides, prompt_text
from . import batch, single


class ReportError(RunError, erep.ReportError):
    """A report cannot start or an item cannot be measured; the message says what to fix."""


# ---------------------------------------------------------------------------- real models


#: Steps of the reference images where the overrides give none (the paper's SD sampling at its defaults).
REFERENCE_STEPS = 20


def reference_prompt(texture_prompt: dict, mesh_file: str, text: str, negative: str, seed: int,
                     prefix: str, size: int = erep.EVAL_SIZE, steps: int = REFERENCE_STEPS,
                     cfg: float = 7.5) -> dict:
    """The paper's reference images as an API prompt: the texture workflow's own checkpoint and ControlNet
    loaders, depth maps of the five canonical views, the prompt, the foreground composited on white."""
    loaders = {}
    for node in texture_prompt.values():
        ct = node.get("class_type")
        if ct in ("CheckpointLoaderSimple", "GTexTestTinyCheckpoint"):
            loaders["ckpt"] = {"class_type": ct, "inputs": dict(node["inputs"])}
        elif ct in ("ControlNetLoader", "GTexTestTinyControlNet"):
            loaders["cn"] = {"class_type": ct, "inputs": dict(node["inputs"])}
    if len(loaders) != 2:
        raise ReportError("the reference images need the workflow's checkpoint and ControlNet loaders "
                          "(CheckpointLoaderSimple and ControlNetLoader); the workflow has "
                          f"{sorted(loaders) or 'neither'}")
    elev = ", ".join(str(e) for e, _ in oracle.CANONICAL_VIEWS)
    azim = ", ".join(str(a) for _, a in oracle.CANONICAL_VIEWS)
    # Node ids of their own: the March 2024 executor reuses a cached output when a node id and its inputs match
    # the previous prompt, whatever the class (the texture workflow's loaders have ids "2", "3", ...).
    return {
        "ref1": loaders["ckpt"],
        "ref2": loaders["cn"],
        "ref3": {"class_type": "CLIPTextEncode", "inputs": {"text": text, "clip": ["ref1", 1]}},
        "ref4": {"class_type": "CLIPTextEncode", "inputs": {"text": negative, "clip": ["ref1", 1]}},
        "ref5": {"class_type": "GTexLoadMesh", "inputs": {"mesh_file": mesh_file}},
        "ref6": {"class_type": "GTexCameraSet", "inputs": {
            "preset": "custom", "elevations": elev, "azimuths": azim, "projection": "perspective",
            "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1, "width": size, "height": size}},
        "ref7": {"class_type": "GTexRenderViews",
                 "inputs": {"mesh": ["ref5", 0], "cameras": ["ref6", 0], "background": 1.0}},
        "ref8": {"class_type": "ControlNetApply", "inputs": {"conditioning": ["ref3", 0], "control_net": ["ref2", 0],
                                                         "image": ["ref7", 0], "strength": 1.0}},
        "ref9": {"class_type": "EmptyLatentImage", "inputs": {"width": size, "height": size,
                                                          "batch_size": len(oracle.CANONICAL_VIEWS)}},
        "ref10": {"class_type": "KSampler", "inputs": {
            "model": ["ref1", 0], "seed": seed, "steps": steps, "cfg": cfg, "sampler_name": "ddim",
            "scheduler": "ddim_uniform", "positive": ["ref8", 0], "negative": ["ref4", 0], "latent_image": ["ref9", 0],
            "denoise": 1.0}},
        "ref11": {"class_type": "VAEDecode", "inputs": {"samples": ["ref10", 0], "vae": ["ref1", 2]}},
        "ref12": {"class_type": "EmptyImage", "inputs": {"width": size, "height": size,
                                                     "batch_size": len(oracle.CANONICAL_VIEWS), "color": 0xFFFFFF}},
        "ref13": {"class_type": "ImageCompositeMasked", "inputs": {
            "destination": ["ref12", 0], "source": ["ref11", 0], "x": 0, "y": 0, "resize_source": False,
            "mask": ["ref7", 2]}},
        "ref14": {"class_type": "SaveImage", "inputs": {"images": ["ref13", 0], "filename_prefix": prefix}},
    }


STAGE_NAMES = {"GTexTextureSpaceSampler": "sampling", "GTexRefInpaint": "inpainting"}


def painting_cameras(host, prompt: dict) -> list[tuple[str, gcam.CameraSet]]:
    """(stage, camera set) feeding the workflow's sampler and inpainting nodes, sampling first, built by the
    plugin's own GTexCameraSet (so presets and custom lists mean what they mean in the graph)."""
    builder = host.nodes.NODE_CLASS_MAPPINGS["GTexCameraSet"]()
    out = []
    for node in prompt.values():
        if node.get("class_type") in ("GTexTextureSpaceSampler", "GTexRefInpaint"):
            link = node["inputs"].get("cameras")
            src = prompt.get(str(link[0])) if isinstance(link, list) else None
            if src is None or src.get("class_type") != "GTexCameraSet":
                raise ReportError(f"the {node['class_type']} cameras do not come straight from a GTexCameraSet; "
                                  "the report cannot tell which texels the workflow painted")
            out.append((STAGE_NAMES[node["class_type"]], builder.build(**src["inputs"])[0]))
    if not any(stage == "sampling" for stage, _ in out):
        raise ReportError("the workflow has no GTexTextureSpaceSampler: it does not texture the mesh")
    return sorted(out, key=lambda sc: sc[0] != "sampling")


def _node_input(prompt: dict, class_type: str, name: str, default=None):
    for node in prompt.values():
        if node.get("class_type") == class_type and name in node["inputs"]:
            return node["inputs"][name]
    return default


def model_items(comfy_path: Path, workflow_name: str, items: list[batch.BatchItem], overrides: Overrides,
                output_dir: Path, tiny_models: bool, progress=None, on_item=None, host_options=None
                ) -> tuple[list[erep.ItemResult], list[tuple[str, str]]]:
    """Texture every item with the workflow (resumable, :func:`batch.run_batch`), generate its reference images
    and measure it. Returns the measured items and the (key, message) of the items whose workflow failed."""
    batch_report = batch.run_batch(comfy_path, workflow_name, items, overrides, output_dir, tiny_models, progress,
                             host_options=host_options)
    for key, message in batch_report.failed:
        if on_item:
            on_item(key, f"FAILED: {message.splitlines()[0]}")
    host = single.start_engine(comfy_path, output_dir, tiny_models, host_options=host_options)
    done = {k for k, _ in batch_report.done + batch_report.skipped}
    results = []
    for k, item in enumerate(items, start=1):
        item_dir = output_dir / item.key
        if item.key not in done:
            continue
        marker = item_dir / erep.METRICS_FILE
        if marker.is_file():
            results.append(erep.ItemResult.load(marker))
            continue
        t0 = time.perf_counter()
        if on_item:
            on_item(item.key, f"item {k}/{len(items)}: reference images and measures")
        info = json.loads((item_dir / batch.DONE_FILE).read_text())
        glb = Path(info["glb"])
        mesh = gloading.load_mesh(str(glb))
        if mesh.texture is None or mesh.uvs is None:
            raise ReportError(f"{glb} has no UVs or no base-colour texture; it is not a GenesisTex export")
        size = int(mesh.texture.shape[0])
        tex_prompt = single.prepare(host, workflow_name, overrides, item.mesh, tiny_models)
        # The workflow does not save its coverage mask: what its sampling and inpainting cameras see is what it
        # painted (both stages paint exactly the texels their views see). The export recorded those cameras.
        coverage, stage_coverage = erep.painted_coverage(mesh, size, erep.export_painting_cameras(glb)
                                                         or painting_cameras(host, tex_prompt))
        metrics, unseen, files = erep.texture_measures(mesh, mesh.texture.float(), coverage, item_dir)
        metrics["coverage_stages"] = stage_coverage
        # reference images
        text = item.prompt if item.prompt is not None else prompt_text(tex_prompt, "positive")
        negative = item.negative if item.negative is not None else overrides.negative or ""
        seed = item.seed if item.seed is not None else (overrides.seed or 0)
        # the reference images take the step count asked of the texture workflow (--steps: every sampler)
        ref = reference_prompt(tex_prompt, _node_input(tex_prompt, "GTexLoadMesh", "mesh_file"), text,
                               negative, seed, f"reference/{item.key}", steps=overrides.steps or REFERENCE_STEPS)
        # (the output folder stays the report's: the executor keeps core SaveImage objects, with the folder
        # they were made with, from item to item; the prefix puts the images in reference/)
        host.set_output_directory(output_dir)
        try:
            host.validate_prompt(ref)
        except Exception as exc:
            raise ReportError(f"the reference-image graph does not validate in this ComfyUI: {exc}") from None
        result = single.execute(host, ref, progress, label=f"item {k}/{len(items)} reference", fresh=False)
        pngs = [Path(f) for f in single.written_files(host, result) if f.endswith(".png")]
        refs = torch.cat([erep.load_png(p) for p in pngs], dim=1) if pngs else None
        if refs is None:
            raise ReportError(f"{item.key}: the reference graph saved no images")
        files["reference"] = erep.save_png(refs, item_dir / "reference.png").name
        results.append(erep.finish_item(item_dir, erep.ItemResult(item.key, str(item.mesh), text, "models",
                                                                  metrics, unseen, files, time.perf_counter() - t0)))
    return results, batch_report.failed


def run_report(items: list[batch.BatchItem], output_dir: Path, mode: str = "oracle",
               config: oracle.PipelineConfig = oracle.PipelineConfig(), comfy_path: Path | None = None,
               workflow_name: str | None = None, overrides: Overrides = Overrides(),
               tiny_models: bool = False, inception_weights: str | None = None, progress=None, log=None,
               host_options=None) -> dict:
    """Run, measure and report every item; returns {"results", "markdown", "html", "dataset"}.

    Inception weights are checked before any item runs when given; without them the report says FID/KID were
    not computed and why."""
    if not items:
        raise ReportError("the report has no items: give a CSV with mesh,prompt rows")
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    note = ""
    if inception_weights is not None or os.environ.get(ginc.ENV_WEIGHTS):
        ginc.find_weights(inception_weights)  # a wrong path fails now, not after hours of texturing
    log = log or (lambda text: None)

    if mode == "oracle":
        results = erep.oracle_results(items, output_dir, config, log)
    elif mode == "models":
        if comfy_path is None or workflow_name is None:
            raise ReportError("--models needs a workflow and a ComfyUI installation (--comfyui)")
        results, failed = model_items(comfy_path, workflow_name, items, overrides, output_dir, tiny_models,
                                      progress, on_item=lambda key, text: log(f"{key}: {text}"),
                                      host_options=host_options)
        if failed:
            note = "Failed items (see genesistex_error.txt in their folders; rerun to retry): " + "; ".join(
                f"{key}: {msg.splitlines()[0][:200]}" for key, msg in failed) + ". "
    else:
        raise ReportError(f"mode must be 'oracle' or 'models', got '{mode}'")
    return erep.finish_report(output_dir, results, inception_weights, note)
