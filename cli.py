"""GenesisTex from the command line: run workflows headless in a ComfyUI installation.

    python -m comfyui_genesistex run WORKFLOW --comfyui PATH [--mesh F] [--prompt T] [--seed N] ...
    python -m comfyui_genesistex batch WORKFLOW --comfyui PATH (--meshes DIR | --csv FILE) --output DIR
        [--server URL ... | --ray [ADDRESS]]
    python -m comfyui_genesistex demo [--comfyui PATH]
    python -m comfyui_genesistex workflows

WORKFLOW is a workflow file (UI or API format) or the name of a shipped one (see `workflows`).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from .gtex_core.errors import GTexError
from .headless import engine, runs, workflows
from .headless.engine import UNET_PRECISIONS, VAE_PRECISIONS, VRAM_MODES, HostOptions
from .headless.errors import RunError, RunInterrupted
from .headless.runs import BatchBoard, ProgressPrinter

ENV_COMFYUI = ("COMFYUI_PATH", "GTEX_COMFYUI_PATH")


def _add_common(p: argparse.ArgumentParser, demo: bool = False) -> None:
    p.add_argument("--comfyui", metavar="PATH",
                   help="ComfyUI installation folder (default: $COMFYUI_PATH or $GTEX_COMFYUI_PATH"
                        + (", else the test host in .host/comfyui" if demo else "") + ")")
    p.add_argument("--output", metavar="DIR", help="output folder (default: "
                   + ("genesistex-output/demo" if demo else "the installation's output folder")
                   + "); files are never overwritten")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_device(p)


def _add_device(p: argparse.ArgumentParser) -> None:
    """ComfyUI's own device and precision options, passed to the in-process ComfyUI (default: as it decides)."""
    g = p.add_argument_group("device and precision (ComfyUI's own options; default: a GPU when there is one)")
    g.add_argument("--cpu", action="store_true", help="run on the CPU")
    g.add_argument("--cuda-device", type=int, metavar="N", help="the CUDA device ComfyUI may use")
    unet = g.add_mutually_exclusive_group()
    for name in UNET_PRECISIONS:
        spellings = sorted({f"--{name.replace('_', '-')}-unet", f"--{name}-unet"})  # ComfyUI: --fp8_e4m3fn-unet
        unet.add_argument(*spellings, dest="unet_precision", action="store_const", const=name,
                          help=f"store and run the diffusion model in {name}")
    vae = g.add_mutually_exclusive_group()
    for name in VAE_PRECISIONS:
        vae.add_argument(f"--{name}-vae", dest="vae_precision", action="store_const", const=name,
                         help="run the VAE on the CPU" if name == "cpu" else f"run the VAE in {name}")
    vram = g.add_mutually_exclusive_group()
    for name in VRAM_MODES:
        vram.add_argument(f"--{name}", dest="vram", action="store_const", const=name,
                          help=f"ComfyUI's --{name} memory mode")
    cache = g.add_mutually_exclusive_group()  # the node-output cache of ComfyUI v0.3.x's own options
    cache.add_argument("--cache-classic", dest="cache", action="store_const", const="classic",
                       help="the host's classic node-output cache (its default)")
    cache.add_argument("--cache-lru", dest="cache_lru", type=int, metavar="N",
                       help="keep at most N node results (ComfyUI v0.3.x)")
    cache.add_argument("--cache-none", dest="cache", action="store_const", const="none",
                       help="keep no node results between items: least memory (ComfyUI v0.3.x)")
    cache.add_argument("--cache-ram", dest="cache_ram", type=float, nargs="?", const=0.0, metavar="GB",
                       help="drop cached node results when free RAM falls under GB (default 4; ComfyUI v0.3.75)")


def host_options(args) -> HostOptions:
    """The device, precision, cache and thread options of the parsed command line, passed on to the engine."""
    cache, cache_size = getattr(args, "cache", None), 0.0
    if getattr(args, "cache_lru", None) is not None:
        cache, cache_size = "lru", float(args.cache_lru)
    elif getattr(args, "cache_ram", None) is not None:
        cache, cache_size = "ram", float(args.cache_ram)
    return HostOptions(cpu=bool(getattr(args, "cpu", False)), unet_precision=getattr(args, "unet_precision", None),
                       vae_precision=getattr(args, "vae_precision", None), vram=getattr(args, "vram", None),
                       cuda_device=getattr(args, "cuda_device", None), threads=int(getattr(args, "threads", 0)),
                       cache=cache, cache_size=cache_size)


def _add_overrides(p: argparse.ArgumentParser, sizes: bool = True) -> None:
    p.add_argument("--prompt", help="positive prompt (the CLIPTextEncode or GTexViewPrompts text feeding 'positive')")
    p.add_argument("--negative", help="negative prompt")
    p.add_argument("--seed", type=int, help="seed of every sampler/refiner in the workflow")
    p.add_argument("--checkpoint", metavar="NAME", help="checkpoint file in models/checkpoints")
    p.add_argument("--controlnet", metavar="NAME", help="ControlNet file in models/controlnet")
    p.add_argument("--lora", metavar="NAME", help="LoRA file in models/loras, applied to the checkpoint's model and "
                                                 "CLIP (core LoraLoader)")
    p.add_argument("--lora-strength", type=float, default=1.0, help="strength of --lora (default 1)")
    if sizes:
        p.add_argument("--steps", dest="steps_all", type=int, metavar="K",
                       help="steps of every GenesisTex sampler and refiner")
        p.add_argument("--view-size", dest="view_size_all", type=int, metavar="PX",
                       help="width and height of every camera set (multiple of 8)")
        p.add_argument("--texture-size", dest="texture_size_all", type=int, metavar="PX",
                       help="texture size of the unwrap and the sampler")
    p.add_argument("--tiny-models", action="store_true",
                   help="replace the checkpoint and ControlNet loaders by tiny random-weight models (tests, demos; "
                        "the textures are noise)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m comfyui_genesistex", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run one workflow headless")
    run.add_argument("workflow", help="workflow file (UI or API format) or shipped workflow name")
    run.add_argument("--mesh", metavar="FILE", help="mesh file to texture (copied into the input folder's "
                                                    "3d/genesistex_cli/ if it is not inside it)")
    _add_overrides(run)
    _add_common(run)

    batch = sub.add_parser("batch", help="run one workflow over many meshes / (mesh, prompt) pairs")
    batch.add_argument("workflow", help="workflow file or shipped workflow name")
    batch.add_argument("--meshes", metavar="DIR", help="every mesh file in this folder")
    batch.add_argument("--csv", metavar="FILE", help="CSV with a header: mesh,prompt[,negative][,seed]; mesh "
                                                     "paths relative to the CSV's folder")
    batch.add_argument("--server", action="append", metavar="URL", default=[],
                       help="run the items on this running ComfyUI server through its HTTP API (repeatable; "
                            "e.g. http://gpu1:8188); --comfyui is then not needed")
    batch.add_argument("--servers-file", metavar="FILE", help="one server URL per line (# comments)")
    batch.add_argument("--server-header", action="append", metavar="'NAME: VALUE'", default=[],
                       help="HTTP header sent to every server (e.g. 'Authorization: Bearer TOKEN'); never printed")
    batch.add_argument("--per-server", type=int, default=1, metavar="N",
                       help="items in flight per server (default 1)")
    batch.add_argument("--item-timeout", type=float, default=3600.0, metavar="S",
                       help="seconds an item may take on a server before it goes to another (default 3600)")
    batch.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                       help="run the items on a Ray cluster, one worker per GPU with the models loaded once: "
                            "'auto' (the cluster this machine belongs to), an address (ray://head:10001, "
                            "head:6379), or nothing for a new local cluster; --comfyui and --output must be paths "
                            "that every worker has (shared storage for --output)")
    batch.add_argument("--ray-workers", type=int, metavar="N",
                       help="with --ray: this many workers (default: as many as the cluster's GPUs allow)")
    batch.add_argument("--ray-gpus-per-worker", type=float, default=1.0, metavar="G",
                       help="with --ray: GPUs each worker takes (default 1; 0 with --ray-workers N and --cpu runs "
                            "on CPUs)")
    _add_overrides(batch)
    _add_common(batch)

    demo = sub.add_parser("demo", help="the full shipped pipeline on the bundled mesh with tiny random-weight models")
    demo.add_argument("--workflow", default="genesistex_paper_sd15", help="shipped workflow to run")
    demo.add_argument("--mesh", metavar="FILE", help="mesh file (default: the bundled assets/spot.obj)")
    _add_common(demo, demo=True)

    sub.add_parser("workflows", help="list the shipped workflows")

    rep = sub.add_parser("report", help="texture (mesh, prompt) items from a CSV, measure them and write an "
                                        "HTML/Markdown report with pictures (resumable)")
    rep.add_argument("csv", help="CSV with a header: mesh,prompt[,negative][,seed]; mesh paths relative to it")
    rep.add_argument("--output", required=True, metavar="DIR", help="report folder (one subfolder per item; "
                                                                     "reruns skip finished items)")
    rep.add_argument("--workflow", metavar="WORKFLOW", help="texture with this workflow in a ComfyUI installation "
                     "(the paper protocol with real models); without it, the oracle models are used")
    rep.add_argument("--comfyui", metavar="PATH", help="ComfyUI installation (with --workflow; default "
                                                       "$COMFYUI_PATH)")
    rep.add_argument("--inception-weights", metavar="FILE", help="FID Inception-V3 weights "
                     "(pt_inception-2015-12-05-6726825d.pth; default $GTEX_INCEPTION_WEIGHTS) for FID/KID")
    rep.add_argument("--view-size", type=int, default=512, help="oracle mode: view size (default 512)")
    rep.add_argument("--texture-size", type=int, default=512, help="oracle mode: texture size (default 512)")
    rep.add_argument("--steps", type=int, default=20, help="oracle mode: sampling steps (default 20)")
    _add_overrides(rep, sizes=False)
    rep.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    rep.add_argument("--quiet", action="store_true", help="no progress output")
    _add_device(rep)

    abl = sub.add_parser("ablation", help="the paper's ablations (style consistency, dynamic alignment, "
                                          "inpainting, img2img) with oracle models; prints the table")
    abl.add_argument("meshes", nargs="*", help="meshes to evaluate (default: the spot.obj example shipped with the "
                                                "package)")
    abl.add_argument("--view-size", type=int, default=512)
    abl.add_argument("--texture-size", type=int, default=512)
    abl.add_argument("--steps", type=int, default=20)
    abl.add_argument("--seed", type=int, default=0)
    abl.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")

    fidp = sub.add_parser("fid", help="FID and KID between two folders of images (Inception-V3, local weights)")
    fidp.add_argument("folder_a")
    fidp.add_argument("folder_b")
    fidp.add_argument("--inception-weights", metavar="FILE", help="default $GTEX_INCEPTION_WEIGHTS")
    fidp.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    return parser


def comfyui_path(arg: str | None, allow_test_host: bool = False) -> Path:
    """The ComfyUI folder from --comfyui, the environment, or (demo only) the repository's test host."""
    candidates = []
    if arg:
        candidates.append((Path(arg).expanduser(), "--comfyui"))
    else:
        for var in ENV_COMFYUI:
            if os.environ.get(var):
                candidates.append((Path(os.environ[var]).expanduser(), f"${var}"))
                break
        if not candidates and allow_test_host:
            candidates.append((engine.DEFAULT_COMFYUI_PATH, "the default test host"))
    if not candidates:
        raise RunError(
            "no ComfyUI given: pass --comfyui /path/to/ComfyUI (the folder with main.py) or set $COMFYUI_PATH")
    path, source = candidates[0]
    if not (path / "nodes.py").is_file() or not (path / "execution.py").is_file():
        hint = ("install the test host with `python scripts/install_host.py`, or pass --comfyui"
                if source == "the default test host" else "point it at the folder that holds main.py and nodes.py")
        raise RunError(f"no ComfyUI at {path} ({source}): {hint}")
    return path.resolve()


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if args.command == "workflows":
        for name, path, title in workflows.shipped_workflows():
            print(f"{name:28s} {title}\n{'':28s} {path}")
        return 0
    try:
        if getattr(args, "threads", 0):
            import torch

            torch.set_num_threads(args.threads)
        options = host_options(args)
        if args.command == "ablation":
            return _ablation(args)
        if args.command == "fid":
            return _fid(args)
        if getattr(args, "output", None):
            _check_output_folder(Path(args.output))
        progress = None if args.quiet else ProgressPrinter(sys.stderr)
        if args.command == "report":
            return _report(args, progress, options)
        if args.command == "demo":
            path = comfyui_path(args.comfyui, allow_test_host=True)
            out = runs.run_demo(path, Path(args.output or "genesistex-output/demo"), args.workflow, args.mesh,
                                progress, host_options=options)
            print(f"glb:       {out['glb']}\nturntable: {out['turntable']}\ntexture:   {out['texture']}")
            print("The demo used tiny random-weight models, so the texture is structured noise. Real textures "
                  "need real checkpoints: put an SD1.5 checkpoint and control_v11f1p_sd15_depth_fp16.safetensors "
                  "in your ComfyUI's models/checkpoints and models/controlnet, then run\n"
                  "  python -m comfyui_genesistex run genesistex_paper_sd15 --comfyui /path/to/ComfyUI "
                  "--mesh your_mesh.glb --prompt \"...\"")
            return 0
        if args.command == "batch" and args.ray is not None:
            return _ray_batch(args, options)
        if args.command == "batch" and (args.server or args.servers_file):
            return _remote_batch(args)
        path = comfyui_path(args.comfyui)
        overrides = runs.overrides_from_args(args)
        if args.command == "run":
            out = runs.run_workflow(path, args.workflow, overrides, args.mesh,
                                    Path(args.output) if args.output else None, args.tiny_models, progress,
                                    host_options=options)
            for line in out["written"]:
                print(line)
            return 0
        if args.command == "batch":
            if not args.meshes and not args.csv:
                raise RunError("batch needs --meshes DIR and/or --csv FILE")
            if not args.output:
                raise RunError("batch needs --output DIR (one subfolder per item; reruns skip finished ones)")
            items = runs.batch_items(args.meshes, args.csv)
            report = runs.run_batch(path, args.workflow, items, overrides, Path(args.output), args.tiny_models,
                                    progress, host_options=options)
            print(report.table())
            return 0 if not report.failed else 1
    except RunInterrupted as exc:  # Ctrl-C: the host stopped at a step boundary
        print(f"stopped: {exc}; finished outputs are kept", file=sys.stderr)
        return 130
    except GTexError as exc:  # raised on purpose (bad input, a failed run): the message says what to fix
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a second Ctrl-C (or one outside a run): at once
        print("interrupted: finished outputs are kept", file=sys.stderr)
        return 130
    return 2


def _remote_batch(args) -> int:
    from .headless import remote

    if not args.meshes and not args.csv:
        raise RunError("batch needs --meshes DIR and/or --csv FILE")
    if not args.output:
        raise RunError("batch needs --output DIR (one subfolder per item; reruns skip finished ones)")
    servers = remote.parse_servers(args.server, args.servers_file, args.server_header)
    items = runs.batch_items(args.meshes, args.csv)
    board = None if args.quiet else BatchBoard(sys.stderr)
    log = (lambda text: None) if args.quiet else board.log
    report = remote.RemoteBatch(servers, args.workflow, items, runs.overrides_from_args(args), Path(args.output),
                                args.tiny_models, args.per_server, args.item_timeout, log, board=board).run()
    print(report.table())
    return 0 if not report.failed else 1


def _ray_batch(args, options: HostOptions) -> int:
    from .headless import cluster

    if args.server or args.servers_file:
        raise RunError("--ray and --server are two routes for one batch: give one of them")
    if not args.meshes and not args.csv:
        raise RunError("batch needs --meshes DIR and/or --csv FILE")
    if not args.output:
        raise RunError("batch needs --output DIR (on storage every Ray worker shares at the same path)")
    comfy = args.comfyui or next((os.environ[v] for v in ENV_COMFYUI if os.environ.get(v)), None)
    if not comfy:  # not checked here: the path is the workers' (each one checks it and says so)
        raise RunError("--ray needs --comfyui PATH: the ComfyUI installation on the Ray workers (or $COMFYUI_PATH)")
    items = runs.batch_items(args.meshes, args.csv)
    board = None if args.quiet else BatchBoard(sys.stderr)
    log = (lambda text: None) if args.quiet else board.log
    address = None if args.ray == "local" else args.ray
    report = cluster.RayBatch(address, Path(comfy).expanduser(), args.workflow, items,
                              runs.overrides_from_args(args), Path(args.output), args.tiny_models,
                              args.ray_workers, args.ray_gpus_per_worker, options, log, board=board).run()
    print(report.table())
    return 0 if not report.failed else 1


def _check_output_folder(path: Path) -> None:
    """--output names a folder (made when missing); an existing file there is refused before any work."""
    if path.exists() and not path.is_dir():
        raise RunError(f"--output {path} is a file, not a folder; give a folder (it is made when missing)")


def _ablation(args) -> int:
    from .gtex_core import loading as gloading
    from .gtex_core.evaluation import ablation, oracle

    meshes = [] if args.meshes else ablation.default_meshes()
    for p in map(Path, args.meshes):
        if not p.is_file():
            raise RunError(f"mesh file not found: {p}")
        meshes.append((p.name, oracle.evaluation_mesh(gloading.load_mesh(str(p)))))
    cfg = oracle.PipelineConfig(view_size=args.view_size, texture_size=args.texture_size, steps=args.steps,
                                seed=args.seed)
    cfg.validate()
    rows = ablation.run_ablation(meshes, cfg, on_row=lambda r: print(f"  {r.mesh}: {r.study} / {r.variant} "
                                                                      f"({r.measures.seconds:.1f} s)", file=sys.stderr))
    print(ablation.ablation_table(rows))
    return 0


def _image_folder(folder: str):
    import torch

    from .gtex_core.evaluation.report import load_png

    d = Path(folder).expanduser()
    if not d.is_dir():
        raise RunError(f"{d} is not a folder of images")
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if len(files) < 2:
        raise RunError(f"{d} holds {len(files)} PNG/JPEG images; FID needs at least 2")
    images = [load_png(p) for p in files]
    sizes = {tuple(i.shape) for i in images}
    if len(sizes) > 1:
        raise RunError(f"{d}: the images have different sizes {sorted(sizes)[:3]}; resize them to one size")
    return torch.stack(images)


def _fid(args) -> int:
    from .gtex_core.evaluation import inception as ginc
    from .gtex_core.evaluation import metrics as gfid

    model = ginc.load_inception(args.inception_weights)  # before reading any image
    feats = []
    for folder in (args.folder_a, args.folder_b):
        imgs = _image_folder(folder)
        feats.append(ginc.extract_features(model, imgs))
    k = gfid.kid(*feats)
    print(f"FID {gfid.fid(*feats):.3f}\nKID {k.mean:.6f} ± {k.std:.6f} ({k.subsets} subsets of {k.subset_size})")
    return 0


def _report(args, progress, options) -> int:
    from .gtex_core.evaluation import oracle
    from .headless.runs import report

    items = runs.batch_items(None, args.csv)
    log = None if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    if args.workflow:
        out = report.run_report(items, Path(args.output), "models", comfy_path=comfyui_path(args.comfyui),
                                workflow_name=args.workflow, overrides=runs.overrides_from_args(args),
                                tiny_models=args.tiny_models, inception_weights=args.inception_weights,
                                progress=progress, log=log, host_options=options)
    else:
        cfg = oracle.PipelineConfig(view_size=args.view_size, texture_size=args.texture_size, steps=args.steps,
                                    seed=args.seed or 0)
        out = report.run_report(items, Path(args.output), "oracle", cfg, inception_weights=args.inception_weights,
                                log=log)
    print(f"report: {out['markdown']}\n        {out['html']}")
    if out["dataset"]:
        d = out["dataset"]
        print(f"FID {d['fid']:.3f}  KID {d['kid']:.6f} ± {d['kid_std']:.6f} over {d['images']} views")
    return 0


if __name__ == "__main__":
    sys.exit(main())
