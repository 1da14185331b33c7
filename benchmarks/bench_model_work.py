"""Model work of the paper pipeline, device-independently: today's settings against the shipped ones, with the
oracle measures that say what the savings cost. Prints Markdown tables.

    python benchmarks/bench_model_work.py [--view-size 256] [--thresholds 0,0.01,0.02,0.05] [--layouts compact,region]

The work is counted as :mod:`gtex_core.model_work` counts it (latent pixels x batch x calls, in evaluations of a
512² view's latent) from what the oracle pipeline asks of its models with the node settings: sampling 4 views x
20 steps with CFG, one inpainting call per painted view (its canvas) x its steps, img2img 8 views (their part
around the object with ``img2img_crop``) x its steps. "Paper" is the workflow before the refinement-cost round
(every view with a blank pixel inpainted on the paper canvas, whole img2img views, 20 img2img steps); "shipped"
the shipped workflow's settings (:data:`headless.workflows.shipped.REFINEMENT`). Black texels: chart texels left
(0, 0, 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"
#: three meshes: UVs of their own (spot, fuze) and none (the teapot: xatlas)
DEFAULT_MESHES = ("spot.obj", "fuze.obj", "teapot.obj")


def run(mesh_name: str, config) -> dict:
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import uv as guv
    from comfyui_genesistex.gtex_core.evaluation import coverage, oracle

    # unwrapped as the workflow's UV Unwrap does for this texture size: the layout decides the blank areas
    m = oracle.evaluation_mesh(gloading.load_mesh(str(MESHES / mesh_name)),
                               guv.UnwrapOptions(texture_size=config.texture_size))
    gt = oracle.ground_truth_texture(m, config.texture_size)
    t0 = time.perf_counter()
    result = oracle.run_pipeline(m, config, gt)
    seconds = time.perf_counter() - t0
    measures = oracle.measure(m, result, gt)
    chart = coverage.texel_face_ids(m, config.texture_size) >= 0
    black = (result.texture.amax(-1) <= 0.0) & chart
    work = {s.name: s.work.view_evaluations for s in result.stages}
    calls = {s.name: s.work.calls for s in result.stages}
    return {"mesh": mesh_name, "work": work, "calls": calls, "total": sum(work.values()), "psnr": measures.render_psnr,
            "seam": measures.seam_ratio, "black": float(black.sum()) / max(1, int(chart.sum())) * 100,
            "seconds": seconds}


def main(argv=None) -> int:
    from comfyui_genesistex.gtex_core.evaluation import oracle
    from comfyui_genesistex.headless.workflows import shipped

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--view-size", type=int, default=256)
    ap.add_argument("--texture-size", type=int, default=512)
    ap.add_argument("--meshes", default=",".join(DEFAULT_MESHES))
    ap.add_argument("--thresholds", help="also sweep the inpainting min_blank over these shares (e.g. 0,0.01)")
    ap.add_argument("--overlaps", help="also sweep the refiners' batching overlap (e.g. 0,0.05; 'none': off)")
    ap.add_argument("--layouts", help="also sweep the inpainting canvas (e.g. compact,region)")
    args = ap.parse_args(argv)
    base = oracle.PipelineConfig(view_size=args.view_size, texture_size=args.texture_size)
    settings = {"paper": base, "shipped": dataclasses.replace(base, **shipped.REFINEMENT.oracle_settings())}
    if args.thresholds:
        for t in args.thresholds.split(","):
            settings[f"min_blank {float(t):g}"] = dataclasses.replace(settings["shipped"], inpaint_min_blank=float(t))
    if args.overlaps:
        for t in args.overlaps.split(","):
            value = None if t == "none" else float(t)
            settings[f"overlap {t}"] = dataclasses.replace(settings["shipped"], batch_overlap=value)
    if args.layouts:
        for t in args.layouts.split(","):
            for crop in (False, True):
                settings[f"canvas {t}, img2img crop {'on' if crop else 'off'}"] = dataclasses.replace(
                    settings["shipped"], inpaint_layout=t, img2img_crop=crop)
    rows = [(label, run(name, cfg)) for name in args.meshes.split(",") for label, cfg in settings.items()]
    print(f"Model work in 512²-view evaluations (oracle pipeline, {args.view_size}² views, "
          f"{args.texture_size}² texture; the work is counted at the node settings)\n")
    print("| mesh | settings | sampling | inpainting | img2img | total | vs paper | model calls (inpainting, img2img) "
          "| render PSNR dB | seam ratio | black texels % | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    paper = {r["mesh"]: r for label, r in rows if label == "paper"}
    for label, r in rows:
        p = paper[r["mesh"]]
        w = r["work"]
        print(f"| {r['mesh']} | {label} | {w.get('sampling', 0):.0f} | {w.get('inpainting', 0):.0f} | "
              f"{w.get('img2img', 0):.0f} | {r['total']:.0f} | {r['total'] / p['total'] * 100:.1f} % | "
              f"{r['calls'].get('inpainting', 0)}, {r['calls'].get('img2img', 0)} | "
              f"{r['psnr']:.2f} ({r['psnr'] - p['psnr']:+.2f}) | {r['seam']:.3f} | {r['black']:.2f} | "
              f"{r['seconds']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
