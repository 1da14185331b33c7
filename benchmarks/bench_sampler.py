"""Texture-space sampler benchmark: prints a Markdown table.

    python benchmarks/bench_sampler.py [--skip-full]

At paper settings (N = 4 views of 512² -> 64² latents, CFG on, latent textures 256², 20 steps):
- our per-step work (mapping: R + compositing + noise; R^-1; dynamic alignment) timed on its own, per device;
- one model step of a full-size SD1.5-architecture UNet + depth ControlNet with random weights (fp32), measured in
  the real ComfyUI engine as the difference between a 2-step and a 1-step run of GTexTextureSpaceSampler
  (both runs share every other cost: geometry, decoding, baking);
- the ratio, and the wall time of the whole node with the tiny test models.
Needs the test host (python scripts/install_host.py, or GTEX_COMFYUI_PATH).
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


def our_step_cost(device: str, steps: int = 20) -> float:
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import uv
    from comfyui_genesistex.gtex_core.diffusion import align, sampling
    from comfyui_genesistex.gtex_core.render import cameras

    m = gloading.load_mesh(str(MESHES / "spot.obj"))
    m, _ = uv.ensure_uvs(m, "keep", uv.UnwrapOptions(texture_size=1024))
    cams = cameras.make_camera_set(cameras.PAPER_SAMPLING, 512, 512)
    views = sampling.build_latent_views(m, cams, 256).to(device)
    noise = sampling.SamplerNoise.generate((4, 4, 64, 64), steps, 0).to(device, torch.float32)
    sig = torch.linspace(14.6, 0.03, steps).tolist() + [0.0]
    sigmas = torch.tensor(sig)
    c = align.AlignSchedule().weights(steps)

    def denoiser(x, s):  # negligible: isolates our work
        return x * 0.5

    sampling.texture_space_sampling(denoiser, sigmas, views, noise, c)  # warm-up
    if device == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    sampling.texture_space_sampling(denoiser, sigmas, views, noise, c)
    if device == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - t) / steps


def node_prompt(steps, model_key=None, cnet_key=None, size=512):
    ckpt = {"class_type": "GTexTestTinyCheckpoint", "inputs": {"seed": 0, "arch": "sd15"}}
    p = {
        "ckpt": ckpt,
        "pos": {"class_type": "CLIPTextEncode", "inputs": {"text": "a cow", "clip": ["ckpt", 1]}},
        "neg": {"class_type": "CLIPTextEncode", "inputs": {"text": "blurry", "clip": ["ckpt", 1]}},
        "cnet": {"class_type": "GTexTestTinyControlNet", "inputs": {"seed": 0, "arch": "sd15"}},
        "mesh": {"class_type": "GTexLoadMesh", "inputs": {"mesh_file": "spot.obj"}},
        "uv": {"class_type": "GTexUVUnwrap", "inputs": {"mesh": ["mesh", 0], "mode": "keep_if_valid",
                                                        "texture_size": 1024, "padding": 4, "resolution": 0,
                                                        "brute_force": False, "chart_iterations": 1}},
        "cams": {"class_type": "GTexCameraSet", "inputs": {"preset": "paper_sampling", "elevations": "0",
                                                           "azimuths": "0", "projection": "perspective",
                                                           "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1,
                                                           "width": size, "height": size}},
        "sched": {"class_type": "GTexDynamicAlignSchedule", "inputs": {
            "shape": "paper", "low": 0.1, "high": 0.9, "rise_end": 0.3,
            "fall_start": 0.7, "values": "0.5", "preview_steps": 20}},
        "gtex": {"class_type": "GTexTextureSpaceSampler", "inputs": {
            "model": ["ckpt", 0], "positive": ["pos", 0], "negative": ["neg", 0], "vae": ["ckpt", 2],
            "mesh": ["uv", 0], "cameras": ["cams", 0], "schedule": ["sched", 0], "seed": 0, "steps": steps,
            "cfg": 7.5, "eta": 1.0, "control_strength": 1.0, "control_start": 0.0, "control_end": 1.0,
            "control_uncond": True, "view_size": 0, "latent_texture_size": 0, "texture_size": 1024,
            "merge_temperature": 1.0, "control_net": ["cnet", 0]}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["gtex", 0]}},
    }
    if model_key:
        p["full_model"] = {"class_type": "GTexTestValue", "inputs": {"key": model_key}}
        p["full_cnet"] = {"class_type": "GTexTestValue", "inputs": {"key": cnet_key}}
        p["full_pos"] = {"class_type": "GTexTestValue", "inputs": {"key": "full_pos"}}
        p["full_neg"] = {"class_type": "GTexTestValue", "inputs": {"key": "full_neg"}}
        p["gtex"]["inputs"].update({"model": ["full_model", 0], "control_net": ["full_cnet", 0],
                                    "positive": ["full_pos", 0], "negative": ["full_neg", 0]})
    return p


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--skip-full", action="store_true", help="skip the full-size SD1.5 model step (minutes on CPU)")
    args = ap.parse_args()
    rows = []

    class Rows(list):
        def append(self, row):
            print(f"  {row[0]}: {row[1]}", flush=True)  # progress: the full-size runs take minutes
            super().append(row)

    rows = Rows()
    ours_cpu = our_step_cost("cpu")
    rows.append(("our work per step (CPU)", f"{ours_cpu * 1000:.1f} ms"))
    ours_gpu = None
    if torch.cuda.is_available():
        ours_gpu = our_step_cost("cuda")
        rows.append(("our work per step (GPU)", f"{ours_gpu * 1000:.2f} ms"))

    from comfyui_genesistex.headless.engine import start_host
    from comfyui_genesistex.headless.testing.real_format_models import build_full_sd15

    work = Path(tempfile.mkdtemp(prefix="gtex_bench_"))
    host = start_host(work)
    shutil.copy(MESHES / "spot.obj", host.input_dir / "spot.obj")
    t = time.perf_counter()
    host.run_prompt(node_prompt(20))
    rows.append(("whole node, tiny models, 4 x 512², 20 steps (CPU)", f"{time.perf_counter() - t:.1f} s"))

    if not args.skip_full:
        model, cnet = build_full_sd15()
        g = torch.Generator().manual_seed(0)
        host.put_value("full_model", model)
        host.put_value("full_cnet", cnet)
        host.put_value("full_pos", [[torch.randn(1, 77, 768, generator=g), {}]])
        host.put_value("full_neg", [[torch.randn(1, 77, 768, generator=g), {}]])
        times = {}
        for steps in (1, 2):
            t = time.perf_counter()
            host.run_prompt(node_prompt(steps, "full_model", "full_cnet"))
            times[steps] = time.perf_counter() - t
        step = times[2] - times[1]
        model_step = step - ours_cpu
        rows.append(("full SD1.5 UNet + ControlNet, one step, batch 4 views x CFG (CPU)", f"{model_step:.1f} s"))
        rows.append(("our work / model step (CPU)", f"{100 * ours_cpu / model_step:.3f} %"))
        rows.append(("whole node, full-size models, 1 step (CPU)", f"{times[1]:.1f} s"))
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, host {host.version}")
    print("| measure | value |\n|---|---|")
    for k, v in rows:
        print(f"| {k} | {v} |")


if __name__ == "__main__":
    main()
