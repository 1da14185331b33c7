"""Bake Views benchmark (issue 41): time and peak memory of baking one channel of per-view images into texture space
(gtex_core.refine.channels.bake_channel, what GTexBakeViews runs) against the sampler's own bake
(gtex_core.render.bake_views) on the same images, and how well each recovers a known map (oracle: the per-view
images are renders of the true map). Prints one Markdown table.

    python benchmarks/bench_bake.py [--quick] [--mesh PATH]

Then the model work of Material Estimate and Normal Estimate per view (UNet calls, latent pixels), counted on tiny
pipelines of the real models' scale.

Rows: channel kind (colour, data, normal from camera frames) x texture size (1024², 2048²; --quick: 512²) x views
(8, 13; the paper's inpainting set and its first eight) at 512² views (--quick: 256²). Columns: seconds, peak
RSS added over the run's start, PSNR of the covered texels against the true map (normals: mean angular error),
the sampler's bake's figures on the same images, and the coverage. Normals are baked as the node does (a
tangent-space map), their error measured against the true map in the same frame. The fill of unseen texels is off
in both, so the figures compare the merges; the node's fill adds the same work to every channel. Both are given
the views' geometry already rendered (as the sampler's bake is in the pipeline); the node renders it once per run.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _status_mb(field: str) -> float:
    line = next(ln for ln in Path("/proc/self/status").read_text().splitlines() if ln.startswith(field + ":"))
    return int(line.split()[1]) / 1024


def _reset_peak() -> float:
    """Reset the high-water mark (Linux) and return the resident MB now."""
    Path("/proc/self/clear_refs").write_text("5")
    return _status_mb("VmRSS")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="512² textures, 256² views (a smoke run)")
    parser.add_argument("--mesh", default=str(REPO / "assets" / "spot.obj"))
    parser.add_argument("--estimate-only", action="store_true", help="only the estimators' model work")
    args = parser.parse_args(argv)
    if args.estimate_only:
        _estimate_work(256 if args.quick else 512)
        return 0

    import torch

    from comfyui_genesistex.gtex_core import loading, render, uv
    from comfyui_genesistex.gtex_core.refine import channels
    from comfyui_genesistex.gtex_core.render.cameras import PAPER_INPAINTING, make_camera_set

    sizes = (512,) if args.quick else (1024, 2048)
    view_size = 256 if args.quick else 512
    print(f"mesh {Path(args.mesh).name}, views {view_size}², torch threads {torch.get_num_threads()}")
    print()
    print("| channel | texture | views | Bake Views s | peak MB | PSNR / angle | sampler's bake s | its PSNR | "
          "coverage |")
    print("|---|---|---|---|---|---|---|---|---|")
    for size in sizes:
        mesh, _ = uv.ensure_uvs(loading.load_mesh(args.mesh), "xatlas", uv.UnwrapOptions(texture_size=size))
        texels = render.texel_geometry(mesh, size)
        pos = texels.position
        truth = {
            "colour": (0.5 + 0.35 * torch.stack([torch.sin(3 * pos[..., 0]), torch.cos(2 * pos[..., 1]),
                                                 torch.sin(2 * pos[..., 2] + 1)], -1)).clamp(0, 1).float(),
            "data": (0.2 + 0.3 * (pos[..., 1:2] + 1)).expand(-1, -1, 3).float(),
            "normal_camera": (texels.normal * 0.5 + 0.5).float(),
        }
        charts = uv.chart_mask(mesh, size, size)  # gutters filled, as in any texture a renderer samples
        truth = {k: uv.fill_gutters(v, charts) for k, v in truth.items()}
        for n_views in (8, 13):
            cams = make_camera_set(PAPER_INPAINTING[:n_views], view_size, view_size)
            views = [render.view_geometry(mesh, c, view_size, view_size) for c in cams]
            warm = torch.stack([render.render_texture(v, truth["colour"]) for v in views])
            channels.bake_channel(mesh, cams, warm, size, "colour", fill=False, views=views)  # untimed warm-up
            render.bake_views(mesh, cams, warm, size, views=views)
            for kind, true_map in truth.items():
                if kind == "normal_camera":
                    images = torch.stack([render.normal_map(v) for v in views])
                else:
                    images = torch.stack([render.render_texture(v, true_map) for v in views])
                base = _reset_peak()
                t0 = time.perf_counter()
                baked, coverage = channels.bake_channel(mesh, cams, images, size, kind, fill=False, views=views)
                ours_s = time.perf_counter() - t0
                peak = _status_mb("VmHWM") - base
                t0 = time.perf_counter()
                sampler, _ = render.bake_views(mesh, cams, images, size, views=views)
                theirs_s = time.perf_counter() - t0
                if kind == "normal_camera":  # the node's tangent-space map against the true one
                    true_tangent = channels.tangent_space_normals(mesh, true_map)

                    def angle(t):
                        cos = ((t * 2 - 1) * (true_tangent * 2 - 1)).sum(-1)[coverage].clamp(-1, 1)
                        return f"{float(torch.rad2deg(torch.acos(cos)).mean()):.2f}°"
                    ours, theirs = angle(baked), "(camera frames: n/a)"
                else:
                    def psnr(t):
                        mse = float(((t - true_map)[coverage] ** 2).mean())
                        return f"{10 * math.log10(1 / max(mse, 1e-12)):.2f} dB"
                    ours, theirs = psnr(baked), psnr(sampler)
                print(f"| {kind} | {size}² | {n_views} | {ours_s:.2f} | {peak:.0f} | {ours} | {theirs_s:.2f} | "
                      f"{theirs} | {float(coverage.float().mean()):.1%} |")
                sys.stdout.flush()
    print()
    print("peak MB: resident memory the bake added at its peak (/proc high-water mark, reset before each bake).")
    _estimate_work(view_size)
    return 0


def _estimate_work(view_size: int) -> None:
    """Model work of Material Estimate and Normal Estimate per view: the UNet calls and latent pixels the node
    counts (its info output), on tiny pipelines of the real models' scale (latents 1/8 of the image, 4 steps at
    768 px), which do the same calls on the same latents as the real ones."""
    import tempfile

    import torch
    from diffusers import MarigoldIntrinsicsPipeline, MarigoldNormalsPipeline

    from comfyui_genesistex.gtex_core.support.model_work import ModelWork
    from comfyui_genesistex.headless.testing import tiny_marigold

    print()
    print(f"Estimators' model work (views {view_size}², processing 768 px, 4 steps):")
    print()
    print("| estimator | views | ensemble | UNet calls | latent pixels per view | 512²-view evaluations per view |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for kind, cls in (("appearance", MarigoldIntrinsicsPipeline), ("normals", MarigoldNormalsPipeline)):
            pipe = cls.from_pretrained(str(tiny_marigold.write_tiny_marigold(f"{tmp}/{kind}", kind, real_scale=True)),
                                       local_files_only=True)
            pipe.set_progress_bar_config(disable=True)
            for n_views, ensemble in ((8, 1), (13, 1), (8, 3)):
                work = ModelWork()
                hook = pipe.unet.register_forward_pre_hook(
                    lambda _m, a, k: work.add(int((a[0] if a else k["sample"]).shape[0]),
                                              *(int(d) for d in (a[0] if a else k["sample"]).shape[2:4])),
                    with_kwargs=True)
                pipe(torch.rand(n_views, 3, view_size, view_size), ensemble_size=ensemble, batch_size=n_views,
                     output_type="pt")
                hook.remove()
                per_view = work.latent_pixels / n_views
                print(f"| {kind} | {n_views} | {ensemble} | {work.calls} | {per_view:,.0f} | "
                      f"{work.view_evaluations / n_views:.1f} |")
    print()
    print("latent pixels: batch x latent height x width summed over the UNet calls (what the nodes' info counts); "
          "the appearance model denoises its two targets in one latent of 4 x 3 channels.")


if __name__ == "__main__":
    sys.exit(main())
