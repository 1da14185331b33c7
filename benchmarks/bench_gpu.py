"""The whole paper pipeline on real-format model files, as one command; prints Markdown tables.

    python benchmarks/bench_gpu.py                 # on the GPU: full-size SD1.5 (fp16) + depth ControlNet,
                                                   # the shipped paper workflow at paper settings
    python benchmarks/bench_gpu.py --sdxl          # ... and the SDXL paper workflow at 1024² on a 16 GB budget
    python benchmarks/bench_gpu.py --cpu --tiny    # smoke run: tiny models, 128² views, 2 steps (CI)
    python benchmarks/bench_gpu.py --compare-refinement   # the paper's refinement settings against the shipped
                                                          # ones: seconds and model work per stage
                                                          # (--repeat 2: both orders, the fastest of each)

What it measures, per workflow:
- seconds per stage (model loading, sampling, inpainting, img2img, export), from the executor's node events;
- the sampler's model step (UNet + ControlNet over 4 views x CFG) as the difference of a 21-step and a 1-step run,
  and our own per-step work (R, R^-1, alignment, compositing, noise) timed alone on the same device;
- peak VRAM (``torch.cuda.max_memory_allocated``) of the sampler with and without style consistency (the paper's
  patches; target <= 1.3x) and of the whole workflow, and the process's peak RSS.

Full mode builds the random-weight files (``headless/testing/real_format_models.py``) once into
``.host/real_format_models`` (SD1.5 ~3 GB on disk, SDXL ~10 GB); weight values do not change time or memory.
Needs the test host (python scripts/install_host.py) or ``--comfyui``.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"

#: The SDXL budget of the issue: the whole workflow must fit a 16 GB card.
SDXL_BUDGET_GB = 16.0
STAGES = {"CheckpointLoaderSimple": "load models", "ControlNetLoader": "load models",
          "GTexTestTinyCheckpoint": "load models", "GTexTestTinyControlNet": "load models",
          "GTexTextureSpaceSampler": "1 sampling", "GTexRefInpaint": "2 inpainting", "GTexImg2ImgRefine": "3 img2img",
          "GTexExportGLB": "4 export", "SaveImage": "4 export"}


def _sync():
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def _peak_vram_gb() -> float:
    return torch.cuda.max_memory_allocated() / 2**30 if torch.cuda.is_available() else float("nan")


def _reset_vram():
    if torch.cuda.is_available():
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats()


def timed_run(host, prompt):
    """Run ``prompt``; return (result, {stage: seconds}) from the executor's ``executing`` events."""
    marks = []

    def listener(event, data):
        if event == "executing" and isinstance(data, dict):
            _sync()
            marks.append((time.perf_counter(), data.get("node")))

    gc.collect()  # the previous run's models: freed before this one loads its own
    host.server.listeners.append(listener)
    try:
        t0 = time.perf_counter()
        result = host.run_prompt(prompt)
        _sync()
        marks.append((time.perf_counter(), None))
    finally:
        host.server.listeners.remove(listener)
    stages = {"whole workflow": marks[-1][0] - t0}
    for (t, node), (t_next, _) in zip(marks, marks[1:]):
        if node is None:
            continue
        stage = STAGES.get(prompt[str(node)]["class_type"], "other nodes")
        stages[stage] = stages.get(stage, 0.0) + (t_next - t)
    return result, stages


def our_step_seconds(device, n_views, view_size, texture_latent, steps=20) -> float:
    """Our per-step work alone (the denoiser is a cheap stand-in) on ``device``."""
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import uv
    from comfyui_genesistex.gtex_core.diffusion import align, sampling
    from comfyui_genesistex.gtex_core.render import cameras

    m = gloading.load_mesh(str(MESHES / "spot.obj"))
    m, _ = uv.ensure_uvs(m, "keep", uv.UnwrapOptions(texture_size=1024))
    cams = cameras.make_camera_set(cameras.PAPER_SAMPLING[:n_views], view_size, view_size)
    views = sampling.build_latent_views(m, cams, texture_latent).to(device)
    h = view_size // 8
    noise = sampling.SamplerNoise.generate((n_views, 4, h, h), steps, 0).to(device, torch.float32)
    sigmas = torch.tensor(torch.linspace(14.6, 0.03, steps).tolist() + [0.0])
    c = align.AlignSchedule().weights(steps)

    def denoiser(x, s):
        return x * 0.5

    sampling.texture_space_sampling(denoiser, sigmas, views, noise, c)  # warm-up
    _sync()
    t = time.perf_counter()
    sampling.texture_space_sampling(denoiser, sigmas, views, noise, c)
    _sync()
    return (time.perf_counter() - t) / steps


def workflow_prompt(host, name, tiny, files, view_size=None, steps=None, mesh="spot.obj"):
    from comfyui_genesistex.headless import workflows

    prompt = workflows.load_prompt(name, host)
    ov = workflows.Overrides(mesh=mesh, steps=steps, view_size=view_size,
                             texture_size=256 if tiny else None)
    if not tiny:
        ov = dataclasses.replace(ov, checkpoint=files["checkpoint"], controlnet=files["controlnet"])
    prompt = workflows.apply_overrides(prompt, ov)
    if tiny:
        prompt = workflows.swap_loaders(prompt, workflows.shipped.VARIANTS[name].arch)
    return prompt


def sampler_only(prompt, steps, style=True, control_uncond=True):
    """The prompt cut down to the sampler (and what feeds it), with ``steps``, optionally without style patches
    or with depth control on the positive prompt only."""
    import copy

    p = copy.deepcopy(prompt)
    sid = next(k for k, n in p.items() if n["class_type"] == "GTexTextureSpaceSampler")
    p[sid]["inputs"]["steps"] = steps
    p[sid]["inputs"]["control_uncond"] = control_uncond
    if not style:
        for k, n in list(p.items()):
            if n["class_type"] == "GTexStyleConsistency":
                for node in p.values():
                    for key, v in node["inputs"].items():
                        if isinstance(v, list) and len(v) == 2 and str(v[0]) == k:
                            node["inputs"][key] = list(n["inputs"]["model" if v[1] == 0 else "vae"])
    keep, todo = set(), [sid]
    while todo:
        k = todo.pop()
        if k in keep:
            continue
        keep.add(k)
        todo += [str(v[0]) for v in p[k]["inputs"].values() if isinstance(v, list) and len(v) == 2]
    p = {k: v for k, v in p.items() if k in keep}
    p["bench_sink"] = {"class_type": "GTexTestSink", "inputs": {"value": [sid, 0]}}
    return p


#: (class, output index) of the info outputs that report the model's work
WORK_OUTPUTS = {"GTexTextureSpaceSampler": ("1 sampling", 4), "GTexRefInpaint": ("2 inpainting", 4),
                "GTexImg2ImgRefine": ("3 img2img", 2)}


def paper_refinement(prompt):
    """The prompt with the refinement settings of the paper and of the workflows before the model-work round:
    every view with a blank pixel inpainted on the paper canvas, one view per model call, img2img on whole views
    with the inpainting's step count."""
    import copy

    p = copy.deepcopy(prompt)
    inpaint = [n for n in p.values() if n["class_type"] == "GTexRefInpaint"]
    for n in inpaint:
        n["inputs"].update(canvas="paper", min_blank=0.0, batch_views=False)
    for n in p.values():
        if n["class_type"] == "GTexImg2ImgRefine":
            n["inputs"].update(crop_views=False, batch_views=False)
            if inpaint:
                n["inputs"]["steps"] = inpaint[0]["inputs"]["steps"]
    return p


def model_work(result, prompt) -> dict:
    """{stage: latent pixels} from the nodes' info outputs (the host's own UNet calls)."""
    import re

    work = {}
    for key, node in prompt.items():
        if node["class_type"] in WORK_OUTPUTS:
            stage, index = WORK_OUTPUTS[node["class_type"]]
            found = re.search(r"([\d,]+) latent pixels", str(result.output(key, index)))
            work[stage] = int(found.group(1).replace(",", "")) if found else 0
    return work


def compare_refinement(host, name, tiny, files, rows, view_size=None, steps=None, repeat=1, mesh="spot.obj"):
    """The whole workflow with the paper's refinement settings and with the shipped ones, side by side: seconds
    per stage and the model's work per stage (in 512²-view evaluations). With ``steps`` (every stage's steps),
    the shipped img2img takes the paper's share of them (7 of 20: at 2 steps, 1). ``repeat`` rounds run both
    settings in turn, the order swapped every round (paper first, then shipped first, ...); the table gives each
    setting's fastest run and a row with every run's seconds."""
    from comfyui_genesistex.gtex_core.support.model_work import VIEW_LATENT_PIXELS
    from comfyui_genesistex.headless.workflows import shipped

    variant = shipped.VARIANTS[name]
    view = view_size or (128 if tiny else variant.view_size)
    prompt = workflow_prompt(host, name, tiny, files, view_size=view if view != variant.view_size else None,
                             steps=steps or (2 if tiny else None), mesh=mesh)
    host.run_prompt(sampler_only(prompt, 1))  # warm-up
    old = paper_refinement(prompt)
    if steps:  # the shipped img2img runs the paper's share of the schedule (7 of 20 steps): the same share of these
        share = shipped.REFINEMENT.img2img_steps / 20
        for n in prompt.values():
            if n["class_type"] == "GTexImg2ImgRefine":
                n["inputs"]["steps"] = max(1, round(steps * share))
    measured, every = {}, {"paper settings": [], "shipped settings": []}
    pair = [("paper settings", old), ("shipped settings", prompt)]
    for round_ in range(max(1, int(repeat))):
        for label, p in (pair if round_ % 2 == 0 else pair[::-1]):
            result, stages = timed_run(host, p)
            every[label].append(stages["whole workflow"])
            if label not in measured or stages["whole workflow"] < measured[label][0]["whole workflow"]:
                measured[label] = (stages, model_work(result, p))
    for stage in ("1 sampling", "2 inpainting", "3 img2img", "whole workflow"):
        (s_old, w_old), (s_new, w_new) = measured["paper settings"], measured["shipped settings"]
        if stage == "whole workflow":
            old, new = sum(w_old.values()), sum(w_new.values())
        else:
            old, new = w_old.get(stage, 0), w_new.get(stage, 0)
        rows.append((name, f"{stage}: seconds, paper / shipped settings",
                     f"{s_old.get(stage, 0):.1f} / {s_new.get(stage, 0):.1f} s "
                     f"({s_old.get(stage, 0) / max(s_new.get(stage, 0), 1e-9):.2f}x)"))
        rows.append((name, f"{stage}: model work, paper / shipped settings",
                     f"{old / VIEW_LATENT_PIXELS:.1f} / {new / VIEW_LATENT_PIXELS:.1f} view-evaluations "
                     f"({100 * new / max(old, 1):.0f} %)"))
    if len(every["paper settings"]) > 1:
        runs = " / ".join(", ".join(f"{t:.1f}" for t in every[label]) for label in every)
        rows.append((name, "whole workflow: every run, paper / shipped settings (s, in run order)", runs))


def bench_workflow(host, name, tiny, files, rows, view_size=None, steps=None):
    from comfyui_genesistex.headless.workflows import shipped

    variant = shipped.VARIANTS[name]
    view = view_size or (128 if tiny else variant.view_size)  # 64² views: spot's 8² latents see no texel
    steps = steps or (2 if tiny else None)
    prompt = workflow_prompt(host, name, tiny, files, view_size=view if view != variant.view_size else None,
                             steps=steps)
    host.run_prompt(sampler_only(prompt, 1))  # warm-up: loads models, compiles kernels
    _reset_vram()
    _, stages = timed_run(host, prompt)
    peak_all = _peak_vram_gb()
    for stage, sec in stages.items():
        rows.append((name, stage, f"{sec:.2f} s"))
    rows.append((name, "peak VRAM, whole workflow", f"{peak_all:.2f} GB" if torch.cuda.is_available() else "n/a (CPU)"))
    if name == "genesistex_paper_sdxl" and torch.cuda.is_available():
        ok = "within" if peak_all <= SDXL_BUDGET_GB else "OVER"
        rows.append((name, f"{SDXL_BUDGET_GB:.0f} GB budget", ok))

    k = 3 if tiny else 21
    step = {}
    for both in (True, False):
        sampler_steps = {}
        for n in (1, k):
            _, st = timed_run(host, sampler_only(prompt, n, control_uncond=both))
            sampler_steps[n] = st["1 sampling"]
        step[both] = (sampler_steps[k] - sampler_steps[1]) / (k - 1)
    device = host.device if str(host.device) != "cpu" else torch.device("cpu")
    ours = our_step_seconds(device, 4, view, 4 * (view // 8))
    rows.append((name, "sampler step, control on both prompts (one 2N call)", f"{step[True] * 1000:.1f} ms"))
    rows.append((name, "sampler step, control on the positive only (two N calls)", f"{step[False] * 1000:.1f} ms"))
    rows.append((name, "our work per step", f"{ours * 1000:.2f} ms ({100 * ours / max(step[True], 1e-9):.1f} % "
                                            "of the step)"))

    peaks = {}
    for style in (False, True):
        _reset_vram()
        host.run_prompt(sampler_only(prompt, 2, style=style))
        peaks[style] = _peak_vram_gb()
    rows.append((name, "peak VRAM sampler, unpatched / style-consistent",
                 f"{peaks[False]:.2f} / {peaks[True]:.2f} GB ({peaks[True] / peaks[False]:.2f}x)"
                 if torch.cuda.is_available() else "n/a (CPU)"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cpu", action="store_true", help="run on the CPU")
    ap.add_argument("--tiny", action="store_true", help="tiny models, 128² views, 2 steps (smoke run)")
    ap.add_argument("--sdxl", action="store_true", help="also the SDXL paper workflow (full mode: ~10 GB of files)")
    ap.add_argument("--comfyui", help="ComfyUI folder (default: the test host)")
    ap.add_argument("--models", default=str(REPO / ".host" / "real_format_models"), help="model file cache")
    ap.add_argument("--json", help="also write the rows to this JSON file")
    ap.add_argument("--view-size", type=int, help="override the workflows' view size (e.g. 128 for a CPU run)")
    ap.add_argument("--steps", type=int, help="override every sampler/refiner's steps")
    ap.add_argument("--compare-refinement", action="store_true",
                    help="only the whole workflow with the paper's refinement settings against the shipped ones")
    ap.add_argument("--mesh", default="spot.obj", help="--compare-refinement: the mesh (from shared/meshes)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="--compare-refinement: rounds of both settings, the order swapped every round; the "
                         "fastest run of each is compared")
    args = ap.parse_args(argv)
    if not (MESHES / args.mesh).is_file():
        ap.error(f"--mesh {args.mesh}: no such file in {MESHES}")

    from comfyui_genesistex.headless.engine import HostOptions, start_host
    from comfyui_genesistex.headless.testing import real_format_models as rfm

    work = Path(tempfile.mkdtemp(prefix="gtex_bench_gpu_"))
    host = start_host(work, args.comfyui, load_plugin=True, load_tiny_models=True,
                             options=HostOptions(cpu=args.cpu))
    for mesh_name in {"spot.obj", args.mesh}:
        shutil.copy(MESHES / mesh_name, host.input_dir / mesh_name)
    names = ["genesistex_paper_sd15"] + (["genesistex_paper_sdxl"] if args.sdxl else [])
    files = {}
    if not args.tiny:
        cache = Path(args.models)
        for arch in ["sd15"] + (["sdxl"] if args.sdxl else []):
            if not rfm.is_built(cache, arch):
                print(f"building the {arch} real-format files in {cache} ...", flush=True)
                rfm.build(cache, arch)
            for kind in ("checkpoints", "controlnet", "loras"):
                host.folder_paths.add_model_folder_path(kind, str(cache))
        files = {"genesistex_paper_sd15": rfm.FILES["sd15"], "genesistex_paper_sdxl": rfm.FILES["sdxl"]}
    rows = []
    for name in names:
        print(f"{name} ...", flush=True)
        if args.compare_refinement:
            compare_refinement(host, name, args.tiny, files.get(name, {}), rows, args.view_size, args.steps,
                               repeat=args.repeat, mesh=args.mesh)
        else:
            bench_workflow(host, name, args.tiny, files.get(name, {}), rows, args.view_size, args.steps)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() and not args.cpu else "none"
    print(f"\n{host.describe()}\nGPU: {gpu}; torch {torch.__version__}; threads {torch.get_num_threads()}; "
          f"{'tiny models' if args.tiny else 'full-size random-weight files'}, "
          f"{f'{args.view_size}² views' if args.view_size else 'the workflows view sizes'}, "
          f"{f'{args.steps} steps' if args.steps else 'their step counts'}"
          f"{f', {args.mesh}' if args.compare_refinement else ''}")
    print("| workflow | measure | value |\n|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} |")
    print(f"| all | peak RSS of the process | {rss:.1f} GB |")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "peak_rss_gb": rss, "host": host.describe()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
