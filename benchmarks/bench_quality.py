"""Quality-measure benchmark: time and peak memory of each weight-free measure and of Inception features, printed
as a Markdown table.

    python benchmarks/bench_quality.py

Per mesh (the bundled meshes, texture 1024², views 512²): reprojection consistency over the 12 ordered pairs of
the paper's 4 sampling views, the coverage report (with unseen areas), the seam report, and SSIM of the 5
canonical renders. Inception: features of 10 images at 512² with the FID Inception-V3 (random weights: the cost
does not depend on them).
"""

from __future__ import annotations

import resource
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import render
    from comfyui_genesistex.gtex_core.evaluation import coverage, inception, metrics, oracle, reprojection, seams
    from comfyui_genesistex.gtex_core.render import cameras

    rows = []
    for name in ("Duck.glb", "fuze.obj", "spot.obj", "trimesh-bunny.ply"):
        m = oracle.evaluation_mesh(gloading.load_mesh(str(MESHES / name)))
        tex = oracle.ground_truth_texture(m, 1024)
        cams = cameras.make_camera_set(cameras.PAPER_SAMPLING, 512, 512)
        views = render.render_view_maps(m, cams, tex, 1.0).color
        _, cov = render.bake_views(m, cams, views, 1024)
        cons, t_cons = timed(lambda: reprojection.reprojection_consistency(m, cams, views))
        covr, t_cov = timed(lambda: coverage.coverage_report(m, cov))
        seam, t_seam = timed(lambda: seams.seam_report(m, tex))
        canon = render.render_view_maps(m, oracle.canonical_cameras(512), tex, 1.0)
        _, t_ssim = timed(lambda: metrics.ssim(canon.color, canon.color, canon.mask.bool()))
        rows.append((f"{name} ({m.num_faces} faces)", t_cons, t_cov, t_seam, t_ssim,
                     f"{covr.area_fraction * 100:.1f} %, {len(covr.unseen)} areas", f"{seam.seam_edges}"))
    print("| mesh | consistency (12 pairs) s | coverage s | seams s | SSIM (5 views) s | coverage | seam edges |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]:.2f} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.2f} | {r[5]} | {r[6]} |")
    model = inception.random_inception(0)
    imgs = torch.rand(10, 512, 512, 3)
    inception.extract_features(model, imgs[:2])  # warm-up
    _, t_inc = timed(lambda: inception.extract_features(model, imgs, batch_size=10))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nInception-V3 features, 10 images 512² -> 299²: {t_inc:.2f} s ({t_inc / 10 * 1000:.0f} ms/image); "
          f"process peak RSS {peak:.0f} MiB; torch threads {torch.get_num_threads()}")


if __name__ == "__main__":
    main()
