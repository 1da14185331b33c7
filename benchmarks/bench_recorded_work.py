"""The model work of the shipped paper workflow as the host does it, recorded in front of each stage's model, beside
the nodes' info outputs and the oracle pipeline's count at the same settings (issue 42). Prints one Markdown table.

    python benchmarks/bench_recorded_work.py [--comfyui DIR] [--real] [--sizes 128/512,256/1024] [--steps 2]

Tiny random-weight models by default (the work depends on shapes only); ``--real`` loads the full-size
real-format SD1.5 files (``gtex_random_sd15.safetensors``, ``gtex_random_control_sd15_depth.pth``) from the host's
models folders. Per stage: model calls and latent pixels per step (batch x latent height x width summed over the
calls, divided by the steps), recorded / info / oracle, and the latent canvases the calls had.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MESH = REPO / "assets" / "spot.obj"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--comfyui", default=str(REPO / ".host" / "comfyui"))
    parser.add_argument("--real", action="store_true", help="the full-size real-format SD1.5 files")
    parser.add_argument("--sizes", default="128/512,128/1024,256/512,256/1024", help="view/texture pairs")
    parser.add_argument("--steps", type=int, default=2)
    args = parser.parse_args(argv)

    from comfyui_genesistex.headless.engine import start_host
    from comfyui_genesistex.headless.testing import recorded_work
    from comfyui_genesistex.headless.workflows import overrides

    host = start_host(Path(tempfile.mkdtemp(prefix="gtex_recorded_")), args.comfyui)
    (host.input_dir / "3d").mkdir(parents=True, exist_ok=True)
    shutil.copy(MESH, host.input_dir / "3d" / MESH.name)
    base = json.loads((REPO / "workflows" / "api" / "genesistex_paper_sd15.api.json").read_text())
    records = host.node_class_mappings["GTexTestRecordModel"].RECORDS
    print(f"{host.version}, {'full-size real-format SD1.5' if args.real else 'tiny models'}, "
          f"{MESH.name}, {args.steps} steps per stage")
    print()
    print("| views / texture | stage | calls per step, recorded / info / oracle | latent pixels per step, recorded / "
          "info / oracle | canvases (latent h x w) |")
    print("|---|---|---|---|---|")
    for pair in args.sizes.split(","):
        view_size, texture_size = (int(v) for v in pair.split("/"))
        ov = overrides.Overrides(view_size=view_size, texture_size=texture_size, steps=args.steps,
                                 mesh=f"3d/{MESH.name}")
        if args.real:
            prompt = overrides.apply_overrides(base, dataclasses.replace(
                ov, checkpoint="gtex_random_sd15.safetensors", controlnet="gtex_random_control_sd15_depth.pth"))
        else:
            prompt = overrides.apply_overrides(overrides.swap_loaders(base, "sd15_lite"), ov)
        prompt, tags = recorded_work.recorded_prompt(prompt, pair)
        for t in tags.values():
            records.pop(t, None)
        result = host.run_prompt(prompt)
        oracle = recorded_work.oracle_work(str(MESH), view_size, texture_size, args.steps)
        for nid, t in tags.items():
            stage, info_index = recorded_work.STAGES[prompt[nid]["class_type"]]
            calls, pixels = recorded_work.work_of(records[t])
            info = re.search(r"(\d+) model calls, ([\d,]+) latent pixels", result.output(nid, info_index))
            i_calls, i_pixels = int(info[1]), int(info[2].replace(",", ""))
            o_calls, o_pixels = oracle[stage]
            shapes = ", ".join(f"{h}x{w}" for h, w in sorted({(h, w) for _, h, w in records[t]}))
            s = args.steps
            print(f"| {view_size}² / {texture_size}² | {stage} | {calls / s:g} / {i_calls / s:g} / {o_calls / s:g} | "
                  f"{pixels / s:,.0f} / {i_pixels / s:,.0f} / {o_pixels / s:,.0f} | {shapes} |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
