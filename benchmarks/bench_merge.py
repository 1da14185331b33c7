"""Merge and bake benchmark (issue 14): how sharp the similarity merge is, and what it and the fill of unpainted
texels do to the oracle pipeline's textures. Prints two Markdown tables.

    python benchmarks/bench_merge.py [--quick] [--mesh PATH]

1. **Merge weights** on the mesh (default: the package's spot.obj) with the paper's 4 sampling views, for several
   temperatures with and without the similarity falloff (weights ∝ s·exp(s/τ) instead of exp(s/τ)):
   - *top (≥2 views)*: median weight of the best view on texels two or more views see;
   - *2nd where best cos ≥ 0.8*: mean and max weight of the second view where the best view sees the texel at
     cos ≥ 0.8 (the paper's intent: ~0);
   - *grazing*: mean weight of views that see a texel at cos < 0.3 while another view sees it;
   - *edge step*: mean weight a view has on its last visible texels (UV neighbours of texels it no longer sees
     but another view does): the jump that draws a seam along its silhouette or occlusion edge;
   - *jump p99.9*: 99.9th percentile of the largest change of a view's weight between neighbouring texels that
     several views see (a seam anywhere).
2. **Oracle pipeline** (gtex_core.evaluation.oracle: ground-truth colour field, style drift, inpainting, img2img)
   before/after: the textured mesh's render PSNR against the ground truth from the five canonical views, texture
   PSNR on all chart texels and on painted ones, seam ratio, the sampled views' disagreement reprojected into
   each other (what the alignment's z_unitex acts on), and the share of chart texels left black (all channels
   < 1/255) after sampling and at the end.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def weight_stats(mesh, cams, texture_size, temperature, falloff):
    import torch
    import torch.nn.functional as F

    from comfyui_genesistex.gtex_core import render as grender

    texels = grender.texel_geometry(mesh, texture_size)
    views = grender.render_geometry(mesh, cams)
    tviews = [grender.texel_view(texels, v) for v in views]
    vis = torch.stack([t.visible for t in tviews])
    sim = torch.stack([t.similarity for t in tviews])
    w = grender.similarity_softmax(sim, vis, temperature, falloff)
    multi = vis.sum(0) >= 2
    top = w.max(0).values[multi]
    order = torch.where(vis, sim, torch.full_like(sim, -1)).argsort(0, descending=True)
    best_cos = sim.gather(0, order[:1])[0]
    second_w = w.gather(0, order[1:2])[0]
    sel = multi & (best_cos >= 0.8)
    grazing = vis & (sim < 0.3) & multi[None]
    # a view's edge: texels it sees with a 4-neighbour it does not see, while some view sees that neighbour
    chart = texels.mask
    others = vis.any(0)
    edge_w = []
    for n in range(len(tviews)):
        not_seen = (~vis[n] & chart & others).float()[None, None]
        near = F.max_pool2d(not_seen, 3, stride=1, padding=1)[0, 0] > 0
        edge = vis[n] & near & multi
        if bool(edge.any()):
            edge_w.append(w[n][edge])
    edge_all = torch.cat(edge_w) if edge_w else torch.zeros(1)
    # the largest change of a view's weight between 4-neighbouring texels that several views see
    jumps = []
    for dim in (1, 2):
        both = multi.narrow(dim - 1, 1, multi.shape[dim - 1] - 1) & multi.narrow(dim - 1, 0, multi.shape[dim - 1] - 1)
        d = w.diff(dim=dim).abs().amax(0)
        jumps.append(d[both])
    jump = torch.cat(jumps)
    return {
        "top": float(top.median()),
        "second_mean": float(second_w[sel].mean()) if bool(sel.any()) else float("nan"),
        "second_max": float(second_w[sel].max()) if bool(sel.any()) else float("nan"),
        "grazing": float(w[grazing].mean()) if bool(grazing.any()) else float("nan"),
        "edge": float(edge_all.mean()),
        "jump": float(jump.quantile(0.999)) if jump.numel() else float("nan"),
    }


def black_share(mesh, texture):
    from comfyui_genesistex.gtex_core import render as grender

    chart = grender.texel_geometry(mesh, texture.shape[0]).mask
    return float(((texture < 1 / 255).all(-1) & chart).sum() / chart.sum())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="smaller views and texture, fewer steps")
    parser.add_argument("--mesh", default=None, help="mesh file (default: the package's spot.obj)")
    args = parser.parse_args(argv)
    import torch

    from comfyui_genesistex.gtex_core import DEMO_MESH
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core.evaluation import oracle
    from comfyui_genesistex.gtex_core.render import cameras as gcam

    torch.manual_seed(0)
    mesh = oracle.evaluation_mesh(gloading.load_mesh(str(args.mesh or DEMO_MESH)))
    size, tex, steps = (128, 256, 8) if args.quick else (256, 512, 16)
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, size, size)

    print(f"## Merge weights ({Path(mesh.source).name}, 4 paper sampling views at {size}², texture {tex}²)\n")
    print("| temperature | falloff | top (≥2 views) | 2nd where best cos ≥ 0.8: mean / max "
          "| grazing (cos < 0.3) | edge step | jump p99.9 |")
    print("|---|---|---|---|---|---|---|")
    for temperature, falloff in ((1.0, False), (1.0, True), (0.2, True), (0.1, True), (0.05, False), (0.05, True),
                                 (0.02, True)):
        s = weight_stats(mesh, cams, tex, temperature, falloff)
        print(f"| {temperature:g} | {'yes' if falloff else 'no'} | {s['top']:.3f} | {s['second_mean']:.3f} / "
              f"{s['second_max']:.3f} | {s['grazing']:.3f} | {s['edge']:.3f} | {s['jump']:.3f} |")

    base = oracle.PipelineConfig(view_size=size, texture_size=tex, steps=steps)
    before = replace(base, merge_temperature=1.0, align_temperature=1.0, merge_falloff=False, fill_unpainted=False,
                     inpaint_blend=False, inpaint_match_colours=False)
    variants = [("before (τ 1, no falloff, no fill, hard inpainting write-back)", before),
                ("fill unpainted only", replace(before, fill_unpainted=True)),
                ("new, inpainting write-back hard (no blend, no colour match)",
                 replace(base, inpaint_blend=False, inpaint_match_colours=False)),
                ("new, blend without colour match", replace(base, inpaint_match_colours=False)),
                ("new, no fill", replace(base, fill_unpainted=False)),
                ("new defaults (τ 0.05 + falloff, fill, blend + colour match)", base),
                ("new, align τ 0.2", replace(base, align_temperature=0.2)),
                ("new, align τ 0.05", replace(base, align_temperature=0.05)),
                ("new, compact inpainting canvas (the view's area)", replace(base, inpaint_layout="compact"))]
    gt = oracle.ground_truth_texture(mesh, tex)
    print(f"\n## Oracle pipeline ({Path(mesh.source).name}, views {size}², texture {tex}², {steps} steps)\n")
    print("| variant | render PSNR | render SSIM | texture PSNR | painted PSNR | seam ratio | view disagreement "
          "| black after sampling | black at the end | s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for label, config in variants:
        t0 = time.perf_counter()
        result = oracle.run_pipeline(mesh, config, gt)
        m = oracle.measure(mesh, result, gt)
        print(f"| {label} | {m.render_psnr:.2f} | {m.render_ssim:.4f} | {m.texture_psnr:.2f} | {m.painted_psnr:.2f} "
              f"| {m.seam_ratio:.3f} | {m.view_disagreement:.4f} "
              f"| {100 * black_share(mesh, result.stages[0].texture):.2f} % "
              f"| {100 * black_share(mesh, result.texture):.2f} % | {time.perf_counter() - t0:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
