"""Refinement benchmark: our own cost per inpainting and per img2img iteration against the model's, printed as
a Markdown table.

    python benchmarks/bench_refine.py [--skip-full]

Our cost: the inpainting epoch (paper's 13 views, 512², texture 1024²) and the img2img epoch (8 views) with
models that return their input, i.e. rendering, blank masks, blur, concatenation, R^-1, histogram matching and the
texture updates, per iteration. Model cost: GTexRefInpaint / GTexImg2ImgRefine in the real engine with a
full-size SD1.5-architecture UNet + ControlNet (random weights, fp32) and the tiny VAE, one inpainting / img2img
view, measured as the difference between a 2-step and a 1-step run and scaled to the paper's 20 steps (ComfyUI runs
`steps` model steps whatever the denoise/strength). Needs the test host.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"


def our_costs():
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import render, uv
    from comfyui_genesistex.gtex_core.refine import epochs as refine
    from comfyui_genesistex.gtex_core.render import cameras

    m = gloading.load_mesh(str(MESHES / "spot.obj"))
    m, _ = uv.ensure_uvs(m, "keep", uv.UnwrapOptions(texture_size=1024))
    size = 1024
    tex = torch.rand(size, size, 3)
    sampling = cameras.make_camera_set(cameras.PAPER_SAMPLING, 512, 512)
    texels = render.texel_geometry(m, size)
    cov = torch.zeros(size, size, dtype=torch.bool)
    for v in render.render_geometry(m, sampling):
        cov |= render.texel_view(texels, v).visible
    inp = cameras.make_camera_set(cameras.PAPER_INPAINTING, 512, 512)
    t = time.perf_counter()
    its = refine.inpaint_epoch(m, inp, tex, cov, sampling[0], lambda r: r.image, 8).iterations
    inpaint = (time.perf_counter() - t) / max(len(its), 1)
    i2i = cameras.make_camera_set(cameras.PAPER_IMG2IMG, 512, 512)
    t = time.perf_counter()
    refine.img2img_epoch(m, i2i, tex, lambda r: r.image * 0.9)
    img2img = (time.perf_counter() - t) / len(i2i)
    return inpaint, len(its), img2img


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skip-full", action="store_true")
    args = ap.parse_args()
    rows = []
    inpaint, n_its, img2img = our_costs()
    rows.append(("our cost per inpainting iteration (13-view set, 512², T 1024, CPU)", f"{inpaint:.2f} s "
                 f"({n_its} iterations ran)"))
    rows.append(("our cost per img2img iteration (8-view set, CPU)", f"{img2img:.2f} s"))
    for r in rows:
        print("  ", *r, flush=True)
    if not args.skip_full:
        from comfyui_genesistex.headless.engine import start_host
        from comfyui_genesistex.headless.testing.real_format_models import build_full_sd15

        host = start_host(Path(tempfile.mkdtemp(prefix="gtex_bench_")))
        shutil.copy(MESHES / "spot.obj", host.input_dir / "spot.obj")
        model, cnet = build_full_sd15()
        g = torch.Generator().manual_seed(0)
        for k, v in (("m", model), ("c", cnet), ("p", [[torch.randn(1, 77, 768, generator=g), {}]]),
                     ("n", [[torch.randn(1, 77, 768, generator=g), {}]]), ("tex", torch.rand(1, 1024, 1024, 3)),
                     ("cov", torch.zeros(1, 1024, 1024))):
            host.put_value("bench_" + k, v)

        def prompt(node, steps):
            common = {"model": ["m", 0], "positive": ["p", 0], "negative": ["n", 0], "vae": ["ckpt", 2],
                      "mesh": ["uv", 0], "texture": ["tex", 0], "cameras": ["cams", 0], "seed": 0, "steps": steps,
                      "cfg": 7.5, "control_strength": 1.0, "control_uncond": True, "control_net": ["c", 0]}
            if node == "GTexRefInpaint":
                common.update({"coverage": ["cov", 0], "denoise": 1.0, "blur_radius": 8, "reference_index": 0})
            else:
                common.update({"strength": 1.0, "histogram_matching": True, "match_space": "rgb"})
            p = {k: {"class_type": "GTexTestValue", "inputs": {"key": "bench_" + k}}
                 for k in ("m", "c", "p", "n", "tex", "cov")}
            p.update({
                "ckpt": {"class_type": "GTexTestTinyCheckpoint", "inputs": {"seed": 0, "arch": "sd15"}},
                "mesh": {"class_type": "GTexLoadMesh", "inputs": {"mesh_file": "spot.obj"}},
                "uv": {"class_type": "GTexUVUnwrap", "inputs": {"mesh": ["mesh", 0], "mode": "keep_if_valid",
                                                                "texture_size": 1024, "padding": 4, "resolution": 0,
                                                                "brute_force": False, "chart_iterations": 1}},
                "cams": {"class_type": "GTexCameraSet", "inputs": {"preset": "custom",
                                                                   "elevations": "0", "azimuths": "90",
                                                                   "projection": "perspective", "fov": 40.0,
                                                                   "distance": 0.0, "ortho_scale": 1.1,
                                                                   "width": 512, "height": 512}},
                "run": {"class_type": node, "inputs": common},
                "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["run", 0]}},
            })
            return p

        for node, label, ours in (("GTexRefInpaint", "inpainting", inpaint), ("GTexImg2ImgRefine", "img2img",
                                                                               img2img)):
            times = {}
            for steps in (1, 2):
                t = time.perf_counter()
                host.run_prompt(prompt(node, steps))
                times[steps] = time.perf_counter() - t
            step = times[2] - times[1]
            model = 20 * step  # the paper's 20 DDIM steps
            rows.append((f"model cost per {label} iteration: full SD1.5 UNet + ControlNet, 20 steps (CPU; "
                         f"{step:.1f} s per step measured)", f"{model:.0f} s"))
            rows.append((f"our {label} cost / model cost (CPU)", f"{100 * ours / model:.3f} %"))
            print("  ", *rows[-2], flush=True)
            print("  ", *rows[-1], flush=True)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    print("| measure | value |\n|---|---|")
    for k, v in rows:
        print(f"| {k} | {v} |")


if __name__ == "__main__":
    main()
