"""The quality report's pure part: measure textured items, write their pictures and the HTML/Markdown report.

An item is one (mesh, prompt) textured by some pipeline; its folder ``<output>/<item key>/`` receives
``turntable.png`` (8 views), ``views.png`` (the five canonical views on white), ``reference.png`` (reference images
of the same views), ``texture.png``, ``coverage.png``, ``seams.png`` and ``metrics.json``, written last: an item
with it is finished and skipped on a rerun. This module textures items with the oracle pipeline
(:func:`oracle_results`), measures any textured mesh (:func:`texture_measures`, :func:`painted_coverage` from the
cameras an export recorded), computes FID and KID over a whole set (:func:`dataset_fid_kid`) and writes the report
(:func:`write_report`: ``report.md`` and ``report.html``, a new numbered name when one exists). Driving ComfyUI
for the real-model mode is the headless layer's (:mod:`headless.runs.report`); nothing here imports it.
"""

from __future__ import annotations

import dataclasses
import html
import json
import time
from pathlib import Path

import torch

from .. import export as gexport
from .. import geometry as gmesh
from .. import loading as gloading
from .. import render as grender
from ..errors import GTexError
from ..render import cameras as gcam
from . import inception as ginc
from . import oracle
from .coverage import coverage_map, coverage_report
from .metrics import fid, kid
from .seams import seam_map, seam_report

METRICS_FILE = "metrics.json"
EVAL_SIZE = 512
PICTURES = ("turntable", "views", "reference", "texture", "coverage", "seams")


class ReportError(GTexError):
    """An item cannot be measured or reported; the message says what to fix."""


# ---------------------------------------------------------------------------- pictures


def save_png(image: torch.Tensor, path: Path) -> Path:
    """(H, W, 3) in [0, 1] -> PNG at ``path``, written atomically (a temporary name, then renamed)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(gexport.texture_to_png(image))
    tmp.replace(path)
    return path


def load_png(path: Path) -> torch.Tensor:
    """A PNG/JPEG file -> (H, W, 3) float32 in [0, 1]."""
    import numpy as np
    from PIL import Image

    with Image.open(path) as im:
        return torch.from_numpy(np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0)


def strip(images: torch.Tensor) -> torch.Tensor:
    """(N, H, W, 3) -> (H, N * W, 3)."""
    return torch.cat(list(images), dim=1)


def split_strip(image: torch.Tensor, n: int) -> torch.Tensor:
    """(H, N * W, 3) -> (N, H, W, 3), the inverse of :func:`strip`."""
    h, w = image.shape[:2]
    if w % n:
        raise ReportError(f"a strip of {w} px does not hold {n} views")
    return torch.stack(list(image.split(w // n, dim=1)))


def canonical_views(mesh: gmesh.GTexMesh, texture: torch.Tensor | None, size: int = EVAL_SIZE) -> grender.ViewMaps:
    """The paper's five evaluation views (front, back, top, both sides) at ``size``² on a white background, with
    a (T, T, 3) ``texture`` (None: the mesh's own)."""
    return grender.render_view_maps(mesh, oracle.canonical_cameras(size), texture, 1.0)


def turntable_views(mesh: gmesh.GTexMesh, texture: torch.Tensor | None = None, views: int = 8, size: int = 256,
                    elevation: float = 15.0) -> torch.Tensor:
    """(views, size, size, 3) renders of ``mesh`` (its own texture unless a (T, T, 3) ``texture``) from evenly
    spaced azimuths, white background."""
    cams = gcam.make_camera_set([(elevation, i * 360.0 / views) for i in range(views)], size, size,
                                name="turntable")
    return grender.render_view_maps(mesh, cams, texture, 1.0).color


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
    def load(path: Path) -> ItemResult:
        return ItemResult(**json.loads(path.read_text()))


def finish_item(item_dir: Path, result: ItemResult) -> ItemResult:
    """Write ``metrics.json``, the marker of a finished item (atomically: it appears only complete)."""
    tmp = item_dir / (METRICS_FILE + ".tmp")
    tmp.write_text(json.dumps(dataclasses.asdict(result), indent=2))
    tmp.replace(item_dir / METRICS_FILE)
    return result


def texture_measures(mesh: gmesh.GTexMesh, texture: torch.Tensor, coverage: torch.Tensor,
                     item_dir: Path) -> tuple[dict, list, dict]:
    """Coverage, seams and their pictures, turntable and canonical views of one mesh with a (T, T, 3) texture
    and its (T, T) bool coverage, written into ``item_dir``. Returns (metrics, unseen-area lines, files)."""
    files = {}
    cov = coverage_report(mesh, coverage)
    seams = seam_report(mesh, texture)
    files["texture"] = save_png(texture, item_dir / "texture.png").name
    files["coverage"] = save_png(coverage_map(mesh, coverage, texture), item_dir / "coverage.png").name
    files["seams"] = save_png(seam_map(texture, seams), item_dir / "seams.png").name
    files["turntable"] = save_png(strip(turntable_views(mesh, texture)), item_dir / "turntable.png").name
    views = canonical_views(mesh, texture)
    files["views"] = save_png(strip(views.color), item_dir / "views.png").name
    metrics = {"coverage": cov.area_fraction, "coverage_texels": cov.texel_fraction, "seam_mean": seams.seam_mean,
               "seam_ratio": seams.ratio, "seam_edges": seams.seam_edges}
    unseen = [u.describe() for u in cov.unseen[:8]]
    return metrics, unseen, files


def painted_coverage(mesh: gmesh.GTexMesh, size: int, painting_cameras) -> tuple[torch.Tensor, dict]:
    """The (T, T) bool texels that the (stage, camera set) painting stages see, in order, and the painted share of
    the surface after each stage ({stage: fraction}). Sampling and inpainting paint exactly the texels their views
    see, so this is a workflow's coverage when it did not save its mask."""
    tg = grender.texel_geometry(mesh, size)
    coverage = torch.zeros((size, size), dtype=torch.bool)
    stage_coverage = {}
    for stage, cams in painting_cameras:
        for t in grender.texel_views(tg, grender.render_geometry(mesh, cams)):
            coverage |= t.visible
        stage_coverage[stage] = coverage_report(mesh, coverage).area_fraction
    return coverage, stage_coverage


def export_painting_cameras(glb_path) -> list[tuple[str, gcam.CameraSet]]:
    """The (stage, camera set) painting stages an export recorded beside ``glb_path`` (its
    ``<stem>.genesistex.json``, :func:`gtex_core.export.read_sidecar`), sampling first; empty when there is no
    sidecar or it records no sampling stage (then the caller finds the cameras in the workflow)."""
    sidecar = gexport.read_sidecar(glb_path)
    cams = list(sidecar.painting_cameras) if sidecar is not None else []
    return cams if any(stage == "sampling" for stage, _ in cams) else []


def oracle_item(item, item_dir: Path, config: oracle.PipelineConfig, on_stage=None) -> ItemResult:
    """Texture one item (``key``, ``mesh`` path, ``prompt``, ``seed`` attributes, e.g. a headless batch item) with
    the oracle pipeline and measure it (see the module docstring for the files)."""
    t0 = time.perf_counter()
    mesh = oracle.evaluation_mesh(gloading.load_mesh(str(item.mesh)))
    if item.seed is not None:
        config = dataclasses.replace(config, seed=item.seed)
    gt = oracle.ground_truth_texture(mesh, config.texture_size)
    result = oracle.run_pipeline(mesh, config, gt, on_stage=on_stage)
    if on_stage:
        on_stage("measuring")
    m = oracle.measure(mesh, result, gt, render_size=EVAL_SIZE)
    item_dir.mkdir(parents=True, exist_ok=True)
    metrics, unseen, files = texture_measures(mesh, result.texture, result.coverage, item_dir)
    metrics.update(view_disagreement=m.view_disagreement, views_psnr=m.views_psnr, render_psnr=m.render_psnr,
                   render_ssim=m.render_ssim, texture_psnr=m.texture_psnr, coverage_stages=m.stage_coverage)
    files["reference"] = save_png(strip(canonical_views(mesh, gt).color), item_dir / "reference.png").name
    return finish_item(item_dir, ItemResult(item.key, str(item.mesh), item.prompt or "", "oracle", metrics, unseen,
                                            files, time.perf_counter() - t0))


def progress_bar(k: int, total: int, key: str, text: str) -> str:
    """A one-line text progress bar of item ``k`` of ``total``."""
    filled = round(20 * (k - 1) / total)
    return f"[{'#' * filled}{'.' * (20 - filled)}] {k}/{total} {key}: {text}"


def oracle_results(items: list, output_dir: Path, config: oracle.PipelineConfig, log) -> list[ItemResult]:
    """Every item textured by the oracle pipeline and measured; finished items (with ``metrics.json``) are
    loaded, not redone. ``log(line)`` receives a progress line per stage and item."""
    results = []
    for k, item in enumerate(items, start=1):
        item_dir = output_dir / item.key
        if (item_dir / METRICS_FILE).is_file():
            results.append(ItemResult.load(item_dir / METRICS_FILE))
            log(progress_bar(k, len(items), item.key, "done before, skipped"))
            continue
        results.append(oracle_item(item, item_dir, config,
                                   on_stage=lambda s, k=k, key=item.key: log(progress_bar(k, len(items), key, s))))
        log(progress_bar(k + 1, len(items), item.key, f"finished in {results[-1].seconds:.1f} s"))
    return results


# ---------------------------------------------------------------------------- FID / KID over the set


def dataset_fid_kid(output_dir: Path, results: list[ItemResult], weights: str | None) -> dict:
    """FID and KID between every item's canonical views and reference images (paper Sec. 4.3)."""
    model = ginc.load_inception(weights)
    n = len(oracle.CANONICAL_VIEWS)
    ours = torch.cat([split_strip(load_png(output_dir / r.key / r.files["views"]), n) for r in results])
    refs = torch.cat([split_strip(load_png(output_dir / r.key / r.files["reference"]), n) for r in results])
    fa, fb = ginc.extract_features(model, ours), ginc.extract_features(model, refs)
    k = kid(fa, fb)
    return {"fid": fid(fa, fb), "kid": k.mean, "kid_std": k.std, "images": int(ours.shape[0])}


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


def write_report(output_dir: Path, results: list[ItemResult], dataset: dict | None,
                 note: str = "") -> tuple[Path, Path]:
    """report.md and report.html (new names when they exist) for ``results``."""
    cols = [c for c in _COLUMNS if any(c[0] in r.metrics for r in results)]
    head = ["item", "prompt"] + [c[1] for c in cols] + ["time s"]
    md = ["# GenesisTex quality report", "", time.strftime("%Y-%m-%d %H:%M"), ""]
    if dataset:
        md += [f"**FID {dataset['fid']:.2f} · KID {1000 * dataset['kid']:.2f} × 10⁻³ "
               f"(± {1000 * dataset['kid_std']:.2f})"
               f"** over {dataset['images']} canonical views against the reference images (paper Sec. 4.3).", ""]
    if note:
        md += [note, ""]
    md += ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for r in results:
        cells = [r.key, r.prompt or "-"] + [f(r.metrics[k]) if k in r.metrics else "-" for k, _, f in cols]
        md.append("| " + " | ".join(c.replace("|", "\\|") for c in cells + [f"{r.seconds:.1f}"]) + " |")
    for r in results:
        md += ["", f"## {r.key}", "", f"mesh `{r.mesh}` · prompt: {r.prompt or '-'} · mode: {r.mode}", ""]
        for label in PICTURES:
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
                       f"</figcaption></figure>" for label in PICTURES if label in r.files)
        unseen = "".join(f"<li>{e(u)}</li>" for u in r.unseen)
        sections.append(f"<section><h2>{e(r.key)}</h2><p>mesh <code>{e(r.mesh)}</code> · prompt: "
                        f"{e(r.prompt or '-')} · mode: {e(r.mode)}</p>{imgs}"
                        + (f"<p>Unseen areas:</p><ul>{unseen}</ul>" if unseen else "") + "</section>")
    summary = (f"<p><b>FID {dataset['fid']:.2f} · KID {1000 * dataset['kid']:.2f} × 10<sup>-3</sup></b> over "
               f"{dataset['images']} canonical views against the reference images.</p>") if dataset else ""
    page = ("<!doctype html><meta charset='utf-8'><title>GenesisTex quality report</title><style>"
            "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
            "padding:4px 8px}figure{display:inline-block;margin:4px;max-width:100%}"
            "img{max-height:256px;max-width:100%}</style>"
            f"<h1>GenesisTex quality report</h1>{summary}<p>{e(note)}</p><table><tr>"
            + "".join(f"<th>{e(h)}</th>" for h in head) + f"</tr>{rows}</table>{''.join(sections)}")
    html_path = _free_name(output_dir, "report", ".html")
    html_path.write_text(page, encoding="utf-8")
    return md_path, html_path


def finish_report(output_dir: Path, results: list[ItemResult], inception_weights: str | None,
                  note: str = "") -> dict:
    """FID/KID over ``results`` (when Inception weights are found; otherwise the note says why not) and the
    report files. Returns {"results", "markdown", "html", "dataset"}."""
    dataset = None
    if results:
        try:
            dataset = dataset_fid_kid(output_dir, results, inception_weights)
        except ginc.InceptionWeightsError as exc:
            note += f"FID/KID not computed: {exc}"
    md, page = write_report(output_dir, results, dataset, note)
    return {"results": results, "markdown": md, "html": page, "dataset": dataset}
