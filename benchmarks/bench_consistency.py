"""Style-consistency benchmark: one UNet forward of a full-size SD1.5-architecture UNet (random weights, fp32),
patched vs unpatched, with CFG (batch 2N: cond and uncond chunks of N views). Prints a Markdown table.

    python benchmarks/bench_consistency.py [--quick]

Cases: N = 4 and 8 views at 64² latents and N = 16 at 32², for unpatched, all-view attention (the paper) and the
reference_neighbours scope (4 views per query); cross-view group norm on in the patched cases. Each case runs in
its own process: "peak MB" is that process's peak resident memory (weights included), "extra MB" the peak above
the memory held after building the model and its inputs. Needs the test host (python scripts/install_host.py).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import tempfile
import time
from pathlib import Path


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def run_case(views, size, variant, queue):
    import torch

    from comfyui_genesistex.headless.engine import start_host
    from comfyui_genesistex.headless.testing.real_format_models import build_full_sd15

    host = start_host(Path(tempfile.mkdtemp(prefix="gtex_bench_")))
    model, _ = build_full_sd15(control_net=False)
    if variant != "unpatched":
        scope = "all_views" if variant == "all views" else "reference_neighbours"
        model = host.node_class_mappings["GTexStyleConsistency"]().patch(model, True, True, scope, 4, False,
                                                                          False)[0]
    import comfy.model_management as mm

    mm.load_models_gpu([model])
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2 * views, 4, size, size, generator=g)
    ctx = torch.randn(1, 77, 768, generator=g).expand(2 * views, -1, -1)
    to = dict(model.model_options.get("transformer_options", {}))
    to["cond_or_uncond"] = [1, 0]
    c = {"c_crossattn": ctx, "transformer_options": to}
    t = torch.full((2 * views,), 5.0)
    wrapper = model.model_options.get("model_function_wrapper")
    base = _rss_mb()
    start = time.perf_counter()
    with torch.no_grad():
        if wrapper is not None:
            wrapper(model.model.apply_model, {"input": x, "timestep": t, "c": c, "cond_or_uncond": [1, 0]})
        else:
            model.model.apply_model(x, t, **c)
    elapsed = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put({"views": views, "latent": size, "variant": variant, "s": elapsed, "peak": peak,
               "extra": peak - base})


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="only N = 4 at 64² (about 5 minutes on 2 CPU cores)")
    args = ap.parse_args()
    cases = [(4, 64), (8, 64), (16, 32)][: 1 if args.quick else 3]
    ctx = mp.get_context("spawn")
    rows = []
    for views, size in cases:
        for variant in ("unpatched", "all views", "neighbours (4)"):
            q = ctx.Queue()
            p = ctx.Process(target=run_case, args=(views, size, variant, q))
            p.start()
            row = None
            while row is None and p.is_alive():
                try:
                    row = q.get(timeout=5)
                except Exception:  # queue.Empty: still running
                    pass
            p.join()
            if row is None:  # killed, e.g. out of memory
                row = {"views": views, "latent": size, "variant": variant, "s": float("nan"),
                       "peak": float("nan"), "extra": float("nan"), "failed": f"exit code {p.exitcode}"}
            rows.append(row)
            print(f"  N={views} {size}² {variant}: {row['s']:.1f} s, peak {row['peak']:.0f} MB, "
                  f"extra {row['extra']:.0f} MB",
                  flush=True)
    import torch

    print(f"torch {torch.__version__}, CPU threads {os.environ.get('GTEX_TORCH_THREADS', '1')}, fp32, batch 2N (CFG)")
    print("| views N | latent | variant | time s | peak MB | extra MB | time / unpatched | peak / unpatched |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        ref = next(x for x in rows if x["views"] == r["views"] and x["variant"] == "unpatched")
        if "failed" in r:
            print(f"| {r['views']} | {r['latent']}² | {r['variant']} | failed ({r['failed']}) | | | | |")
            continue
        print(f"| {r['views']} | {r['latent']}² | {r['variant']} | {r['s']:.1f} | {r['peak']:.0f} | {r['extra']:.0f} | "
              f"{r['s'] / ref['s']:.2f} | {r['peak'] / ref['peak']:.2f} |")


if __name__ == "__main__":
    main()
