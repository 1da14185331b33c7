"""Quality reports: run the pipeline over (mesh, prompt) items, measure, and write pictures and a metric table.

    oracle:  every item textured by :mod:`gtex_core.evaluation`'s oracle pipeline (no ComfyUI, no weights)
    models:  every item textured by a workflow in a ComfyUI installation (the user's checkpoint and depth
             ControlNet, or the tiny random-weight models), plus the paper's reference images (Sec. 4.3) from the
             same checkpoint + ControlNet, depth maps and prompt, background white

Per item, ``<output>/<item key>/`` receives: ``turntable.png`` (8 views), ``views.png`` (the five canonical views
on white), ``reference.png`` (the reference images of the same views), ``texture.png``, ``coverage.png``,
``seams.png`` and ``metrics.json``, written last: an item with it is finished and skipped on a rerun. The report
(``report.md``, ``report.html``; a new numbered name when one exists) covers every finished item; with Inception
weights it adds FID and KID between the canonical views and the references over the whole set.
"""

from __future__ import annotations

import dataclasses
import html
import json
import os
import time
from pathlib import Path

import torch

from ..gtex_core import cameras as gcam
from ..gtex_core import evaluation as gev
from ..gtex_core import export as gexport
from ..gtex_core import fid as gfid
from ..gtex_core import inception as ginc
from ..gtex_core import mesh as gmesh
from ..gtex_core import quality as gq
from ..gtex_core import render as grender
from . import runner
from . import workflow

METRICS_FILE = "metrics.json"
EVAL_SIZE = 512


class ReportError(runner.RunError):
    """A report cannot start or an item cannot be measured; the message says what to fix."""


# ---------------------------------------------------------------------------- pictures


def save_png(image: torch.Tensor, path: Path) -> Path:
    """(H, W, 3) in [0, 1] -> PNG at ``path``, written atomically (a temporary name, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(gexport.texture_to_png(image))
    tmp.replace(path)
    return path


def load_png(path: Path) -> torch.Tensor:
    import numpy as np
    from PIL import Image

    with Image.open(path) as im:
        return torch.from_numpy(np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0)


def strip(images: torch.Tensor) -> torch.Tensor:
    """(N, H, W, 3) -> (H, N * W, 3)."""
    return torch.cat(list(images), dim=1)


def canonical_views(mesh: gmesh.GTexMesh, texture: torch.Tensor | None, size: int = EVAL_SIZE) -> grender.ViewMaps:
    """The paper's five evaluation views (front, back, top, both sides) on a white background."""
    return grender.render_view_maps(mesh, gev.canonical_cameras(size), texture, 1.0)


# ---------------------------------------------------------------------------- items


@dataclasses.dataclass
class ItemResult:
    key: str
    mesh: str
    prompt: str
    mode: str
    metrics: dict
    unseen: list
    files: dict
    seconds: float

    @staticmethod
    def load(path: Path) -> "ItemResult":
        return ItemResult(**json.loads(path.read_text()))


def _finish_item(item_dir: Path, result: ItemResult) -> ItemResult:
    tmp = item_dir / (METRICS_FILE + ".tmp")
    tmp.write_text(json.dumps(dataclasses.asdict(result), indent=2))
    tmp.replace(item_dir / METRICS_FILE)  # the marker appears only complete
    return result


def _texture_measures(mesh, texture, coverage, item_dir: Path) -> tuple[dict, list, dict]:
    """Coverage, seams and their pictures, turntable and canonical views of one textured mesh."""
    files = {}
    cov = gq.coverage_report(mesh, coverage)
    seams = gq.seam_report(mesh, texture)
    files["texture"] = save_png(texture, item_dir / "texture.png").name
    files["coverage"] = save_png(gq.coverage_map(mesh, coverage, texture), item_dir / "coverage.png").name
    files["seams"] = save_png(gq.seam_map(texture, seams), item_dir / "seams.png").name
    files["turntable"] = save_png(strip(runner.turntable_views(mesh, texture)), item_dir / "turntable.png").name
    views = canonical_views(mesh, texture)
    files["views"] = save_png(strip(views.color), item_dir / "views.png").name
    metrics = {"coverage": cov.area_fraction, "coverage_texels": cov.texel_fraction, "seam_mean": seams.seam_mean,
               "seam_ratio": seams.ratio, "seam_edges": seams.seam_edges}
    unseen = [u.describe() for u in cov.unseen[:8]]
    return metrics, unseen, files


def oracle_item(item: runner.BatchItem, item_dir: Path, config: gev.PipelineConfig, on_stage=None) -> ItemResult:
    """Texture one item with the oracle pipeline and measure it (see the module docstring for the files)."""
    t0 = time.perf_counter()
    mesh = gev.evaluation_mesh(gmesh.load_mesh(str(item.mesh)))
    if item.seed is not None:
        config = dataclasses.replace(config, seed=item.seed)
    gt = gev.ground_truth_texture(mesh, config.texture_size)
    result = gev.run_pipeline(mesh, config, gt, on_stage=on_stage)
    if on_stage:
        on_stage("measuring")
    m = gev.measure(mesh, result, gt, render_size=EVAL_SIZE)
    item_dir.mkdir(parents=True, exist_ok=True)
    metrics, unseen, files = _texture_measures(mesh, result.texture, result.coverage, item_dir)
    metrics.update(view_disagreement=m.view_disagreement, views_psnr=m.views_psnr, render_psnr=m.render_psnr,
                   render_ssim=m.render_ssim, texture_psnr=m.texture_psnr, coverage_stages=m.stage_coverage)
    files["reference"] = save_png(strip(canonical_views(mesh, gt).color), item_dir / "reference.png").name
    return _finish_item(item_dir, ItemResult(item.key, str(item.mesh), item.prompt or "", "oracle", metrics, unseen,
                                             files, time.perf_counter() - t0))


# ---------------------------------------------------------------------------- real models


def reference_prompt(texture_prompt: dict, mesh_file: str, text: str, negative: str, seed: int,
                     prefix: str, size: int = EVAL_SIZE, steps: int = 20, cfg: float = 7.5) -> dict:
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
    elev = ", ".join(str(e) for e, _ in gev.CANONICAL_VIEWS)
    azim = ", ".join(str(a) for _, a in gev.CANONICAL_VIEWS)
    # Node ids of their own: the March 2024 executor reuses a cached output when a node id and its inputs match
    # the previous prompt, whatever the class (the texture workflow's loaders have ids "2", "3", ...).
    return {
        "ref1": loaders["ckpt"],
        "ref2": loaders["cn"],
        "ref3": {"class_type": "CLIPTextEncode", "inputs": {"text": text, "clip": ["ref1", 1]}},
        "ref4": {"class_type": "CLIPTextEncode", "inputs": {"text": negative, "clip": ["ref1", 1]}},
        "ref5": {"class_type": "GTexLoadMesh", "inputs": {"mesh_file": mesh_file}},
        "ref6": {"class_type": "GTexCameraSet", "inputs": {
            "preset": "custom (lists below)", "elevations": elev, "azimuths": azim, "projection": "perspective",
            "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1, "width": size, "height": size}},
        "ref7": {"class_type": "GTexRenderViews", "inputs": {"mesh": ["ref5", 0], "cameras": ["ref6", 0], "background": 1.0}},
        "ref8": {"class_type": "ControlNetApply", "inputs": {"conditioning": ["ref3", 0], "control_net": ["ref2", 0],
                                                         "image": ["ref7", 0], "strength": 1.0}},
        "ref9": {"class_type": "EmptyLatentImage", "inputs": {"width": size, "height": size,
                                                          "batch_size": len(gev.CANONICAL_VIEWS)}},
        "ref10": {"class_type": "KSampler", "inputs": {
            "model": ["ref1", 0], "seed": seed, "steps": steps, "cfg": cfg, "sampler_name": "ddim",
            "scheduler": "ddim_uniform", "positive": ["ref8", 0], "negative": ["ref4", 0], "latent_image": ["ref9", 0],
            "denoise": 1.0}},
        "ref11": {"class_type": "VAEDecode", "inputs": {"samples": ["ref10", 0], "vae": ["ref1", 2]}},
        "ref12": {"class_type": "EmptyImage", "inputs": {"width": size, "height": size,
                                                     "batch_size": len(gev.CANONICAL_VIEWS), "color": 0xFFFFFF}},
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


def model_items(comfy_path: Path, workflow_name: str, items: list[runner.BatchItem], overrides: workflow.Overrides,
                output_dir: Path, tiny_models: bool, progress=None, on_item=None, host_options=None
                ) -> tuple[list[ItemResult], list[tuple[str, str]]]:
    """Texture every item with the workflow (resumable, :func:`runner.run_batch`), generate its reference images
    and measure it. Returns the measured items and the (key, message) of the items whose workflow failed."""
    batch = runner.run_batch(comfy_path, workflow_name, items, overrides, output_dir, tiny_models, progress,
                             host_options=host_options)
    for key, message in batch.failed:
        if on_item:
            on_item(key, f"FAILED: {message.splitlines()[0]}")
    host = runner.start_engine(comfy_path, output_dir, tiny_models, host_options=host_options)
    done = {k for k, _ in batch.done + batch.skipped}
    results = []
    for k, item in enumerate(items, start=1):
        item_dir = output_dir / item.key
        if item.key not in done:
            continue
        marker = item_dir / METRICS_FILE
        if marker.is_file():
            results.append(ItemResult.load(marker))
            continue
        t0 = time.perf_counter()
        if on_item:
            on_item(item.key, f"item {k}/{len(items)}: reference images and measures")
        info = json.loads((item_dir / runner.DONE_FILE).read_text())
        glb = Path(info["glb"])
        mesh = gmesh.load_mesh(str(glb))
        if mesh.texture is None or mesh.uvs is None:
            raise ReportError(f"{glb} has no UVs or no base-colour texture; it is not a GenesisTex export")
        size = int(mesh.texture.shape[0])
        tex_prompt = runner.prepare(host, workflow_name, overrides, item.mesh, tiny_models)
        # The workflow does not save its coverage mask: what its sampling and inpainting cameras see is what it
        # painted (both stages paint exactly the texels their views see).
        tg = grender.texel_geometry(mesh, size)
        coverage = torch.zeros((size, size), dtype=torch.bool)
        stage_coverage = {}
        for stage, cams in painting_cameras(host, tex_prompt):
            for t in grender.texel_views(tg, grender.render_geometry(mesh, cams)):
                coverage |= t.visible
            stage_coverage[stage] = gq.coverage_report(mesh, coverage).area_fraction
        metrics, unseen, files = _texture_measures(mesh, mesh.texture.float(), coverage, item_dir)
        metrics["coverage_stages"] = stage_coverage
        # reference images
        prompt_text = item.prompt if item.prompt is not None else _node_input(tex_prompt, "CLIPTextEncode", "text", "")
        negative = item.negative if item.negative is not None else overrides.negative or ""
        seed = item.seed if item.seed is not None else (overrides.seed or 0)
        ref = reference_prompt(tex_prompt, _node_input(tex_prompt, "GTexLoadMesh", "mesh_file"), prompt_text,
                               negative, seed, f"reference/{item.key}")
        host.set_output_directory(item_dir)
        try:
            host.validate_prompt(ref)
        except Exception as exc:
            raise ReportError(f"the reference-image graph does not validate in this ComfyUI: {exc}") from None
        result = runner.execute(host, ref, progress, label=f"item {k}/{len(items)} reference", fresh=False)
        pngs = [Path(f) for f in runner.written_files(host, result) if f.endswith(".png")]
        refs = torch.cat([load_png(p) for p in pngs], dim=1) if pngs else None
        if refs is None:
            raise ReportError(f"{item.key}: the reference graph saved no images")
        files["reference"] = save_png(refs, item_dir / "reference.png").name
        results.append(_finish_item(item_dir, ItemResult(item.key, str(item.mesh), prompt_text, "models", metrics,
                                                         unseen, files, time.perf_counter() - t0)))
    return results, batch.failed


# ---------------------------------------------------------------------------- FID / KID over the set


def split_strip(image: torch.Tensor, n: int) -> torch.Tensor:
    h, w = image.shape[:2]
    if w % n:
        raise ReportError(f"a strip of {w} px does not hold {n} views")
    return torch.stack(list(image.split(w // n, dim=1)))


def dataset_fid_kid(output_dir: Path, results: list[ItemResult], weights: str | None) -> dict:
    """FID and KID between every item's canonical views and reference images (paper Sec. 4.3)."""
    model = ginc.load_inception(weights)
    n = len(gev.CANONICAL_VIEWS)
    ours = torch.cat([split_strip(load_png(output_dir / r.key / r.files["views"]), n) for r in results])
    refs = torch.cat([split_strip(load_png(output_dir / r.key / r.files["reference"]), n) for r in results])
    fa, fb = ginc.extract_features(model, ours), ginc.extract_features(model, refs)
    k = gfid.kid(fa, fb)
    return {"fid": gfid.fid(fa, fb), "kid": k.mean, "kid_std": k.std, "images": int(ours.shape[0])}


# ---------------------------------------------------------------------------- the report


_COLUMNS = (("coverage_stages", "coverage % by stage", lambda v: " → ".join(f"{k} {100 * x:.1f}"
                                                                           for k, x in v.items())),
            ("coverage", "coverage %", lambda v: f"{100 * v:.1f}"),
            ("seam_ratio", "seam ratio ↓", lambda v: f"{v:.2f}"),
            ("view_disagreement", "view disagreement ×100 ↓", lambda v: f"{100 * v:.2f}"),
            ("render_psnr", "render PSNR dB ↑", lambda v: f"{v:.2f}"),
            ("render_ssim", "render SSIM ↑", lambda v: f"{v:.3f}"),
            ("texture_psnr", "texture PSNR dB ↑", lambda v: f"{v:.2f}"))


def _free_name(folder: Path, stem: str, suffix: str) -> Path:
    path = folder / f"{stem}{suffix}"
    k = 2
    while path.exists():
        path = folder / f"{stem}_{k}{suffix}"
        k += 1
    return path


def write_report(output_dir: Path, results: list[ItemResult], dataset: dict | None, note: str = "") -> tuple[Path, Path]:
    """report.md and report.html (new names when they exist) for ``results``."""
    cols = [c for c in _COLUMNS if any(c[0] in r.metrics for r in results)]
    head = ["item", "prompt"] + [c[1] for c in cols] + ["time s"]
    md = ["# GenesisTex quality report", "", time.strftime("%Y-%m-%d %H:%M"), ""]
    if dataset:
        md += [f"**FID {dataset['fid']:.2f} · KID {1000 * dataset['kid']:.2f} × 10⁻³ (± {1000 * dataset['kid_std']:.2f})"
               f"** over {dataset['images']} canonical views against the reference images (paper Sec. 4.3).", ""]
    if note:
        md += [note, ""]
    md += ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in results:
        cells = [r.key, r.prompt or "-"] + [f(r.metrics[k]) if k in r.metrics else "-" for k, _, f in cols]
        md.append("| " + " | ".join(c.replace("|", "\\|") for c in cells + [f"{r.seconds:.1f}"]) + " |")
    for r in results:
        md += ["", f"## {r.key}", "", f"mesh `{r.mesh}` · prompt: {r.prompt or '-'} · mode: {r.mode}", ""]
        for label in ("turntable", "views", "reference", "texture", "coverage", "seams"):
            if label in r.files:
                md.append(f"![{label}]({r.key}/{r.files[label]})")
        if r.unseen:
            md += ["", "Unseen areas:"] + [f"- {u}" for u in r.unseen]
    md_path = _free_name(output_dir, "report", ".md")
    md_path.write_text("\n".join(md) + "\n", encoding="utf-8")

    e = html.escape
    rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in
                                    [r.key, r.prompt or "-"] + [f(r.metrics[k]) if k in r.metrics else "-"
                                                                for k, _, f in cols] + [f"{r.seconds:.1f}"]) + "</tr>"
                   for r in results)
    sections = []
    for r in results:
        imgs = "".join(f"<figure><img src='{e(r.key)}/{e(r.files[label])}' loading='lazy'><figcaption>{label}"
                       f"</figcaption></figure>" for label in ("turntable", "views", "reference", "texture",
                                                               "coverage", "seams") if label in r.files)
        unseen = "".join(f"<li>{e(u)}</li>" for u in r.unseen)
        sections.append(f"<section><h2>{e(r.key)}</h2><p>mesh <code>{e(r.mesh)}</code> · prompt: "
                        f"{e(r.prompt or '-')} · mode: {e(r.mode)}</p>{imgs}"
                        + (f"<p>Unseen areas:</p><ul>{unseen}</ul>" if unseen else "") + "</section>")
    summary = (f"<p><b>FID {dataset['fid']:.2f} · KID {1000 * dataset['kid']:.2f} × 10<sup>-3</sup></b> over "
               f"{dataset['images']} canonical views against the reference images.</p>") if dataset else ""
    page = ("<!doctype html><meta charset='utf-8'><title>GenesisTex quality report</title><style>"
            "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
            "padding:4px 8px}figure{display:inline-block;margin:4px;max-width:100%}img{max-height:256px;max-width:100%}</style>"
            f"<h1>GenesisTex quality report</h1>{summary}<p>{e(note)}</p><table><tr>"
            + "".join(f"<th>{e(h)}</th>" for h in head) + f"</tr>{rows}</table>{''.join(sections)}")
    html_path = _free_name(output_dir, "report", ".html")
    html_path.write_text(page, encoding="utf-8")
    return md_path, html_path


def run_report(items: list[runner.BatchItem], output_dir: Path, mode: str = "oracle",
               config: gev.PipelineConfig = gev.PipelineConfig(), comfy_path: Path | None = None,
               workflow_name: str | None = None, overrides: workflow.Overrides = workflow.Overrides(),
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

    def bar(k: int, key: str, text: str) -> str:
        filled = round(20 * (k - 1) / len(items))
        return f"[{'#' * filled}{'.' * (20 - filled)}] {k}/{len(items)} {key}: {text}"

    if mode == "oracle":
        results = []
        for k, item in enumerate(items, start=1):
            item_dir = output_dir / item.key
            if (item_dir / METRICS_FILE).is_file():
                results.append(ItemResult.load(item_dir / METRICS_FILE))
                log(bar(k, item.key, "done before, skipped"))
                continue
            results.append(oracle_item(item, item_dir, config,
                                       on_stage=lambda s, k=k, key=item.key: log(bar(k, key, s))))
            log(bar(k + 1, item.key, f"finished in {results[-1].seconds:.1f} s"))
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
    dataset = None
    if results:
        try:
            dataset = dataset_fid_kid(output_dir, results, inception_weights)
        except ginc.InceptionWeightsError as exc:
            note += f"FID/KID not computed: {exc}"
    md, page = write_report(output_dir, results, dataset, note)
    return {"results": results, "markdown": md, "html": page, "dataset": dataset}
