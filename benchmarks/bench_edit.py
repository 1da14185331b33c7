"""Local re-texturing with the oracle models; prints a table.

A disc drawn on the front view of a textured mesh (Duck) is lifted into the texture, the texture there is painted
over (the "old" texture), and the edit repaints only that region.

    python benchmarks/bench_edit.py [--mesh PATH] [--view-size 256] [--texture-size 512] [--steps 12]

Rows: the whole texture re-sampled (no edit mask: what the sampler did before), the region re-sampled and the
rest pasted back afterwards (no tie), the kept part tied during sampling with a hard mask, and tied with the
default grow/feather. Columns: see ``gtex_core/evaluation/edits.EditMeasures``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh", default=str(REPO.parent / "shared" / "meshes" / "Duck.glb"))
    parser.add_argument("--view-size", type=int, default=256)
    parser.add_argument("--texture-size", type=int, default=512)
    parser.add_argument("--steps", type=int, default=12)
    args = parser.parse_args()

    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core.evaluation import edits, oracle
    from comfyui_genesistex.gtex_core.refine import edit as gedit

    mesh = oracle.evaluation_mesh(gloading.load_mesh(args.mesh))
    t = args.texture_size
    cfg = oracle.PipelineConfig(view_size=args.view_size, texture_size=t, steps=args.steps)
    truth = oracle.ground_truth_texture(mesh, t)
    charts = edits.charts_of(mesh, t)
    stroke = edits.disc_on_front_view(mesh, args.view_size, t)
    region = (stroke >= 0.5).float()
    old = edits.damaged(truth, region)
    soft = gedit.grow_and_feather(region, grow=2, feather=6, charts=charts)
    rows = [("whole texture re-sampled (no edit mask)", None),
            ("region re-sampled, rest pasted back after (no tie, hard mask)",
             oracle.EditInputs(old, region, tie=False)),
            ("kept part tied during sampling, hard mask", oracle.EditInputs(old, region)),
            ("kept part tied, mask grown 2 + feathered 6 texels", oracle.EditInputs(old, soft))]
    print(f"{Path(args.mesh).name}, {cfg.view_size}² views, {t}² texture, {cfg.steps} steps; region: "
          f"{100 * float(region[charts].mean()):.1f} % of the chart texels", file=sys.stderr)
    print("| variant | kept texels: max change (8-bit) | kept PSNR | edited PSNR | edge / inside step | s |")
    print("|---|---|---|---|---|---|")
    for label, edit in rows:
        t0 = time.perf_counter()
        result = oracle.run_pipeline(mesh, dataclasses.replace(cfg), truth, edit=edit)
        mask = region if edit is None else edit.mask
        m = edits.edit_measures(result.texture, old, truth, mask, charts)
        print(f"| {label} | {m.kept_max_change:.0f} | {m.kept_psnr:.2f} | {m.edited_psnr:.2f} | "
              f"{m.edge_ratio:.2f} | {time.perf_counter() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
