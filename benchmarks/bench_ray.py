"""``batch --ray`` benchmark (issue 43) on a local Ray cluster of this machine: items per hour and the time to the
first finished item with one worker against two (tiny models, the shipped fast preview), and the driver's own cost
per item, measured with a model-free stand-in worker whose items take a known time. Prints two Markdown tables.

    python benchmarks/bench_ray.py [--items N] [--comfyui PATH] [--stand-in-seconds S] [--quick]

The local cluster has as many logical GPUs as workers (the workers ask for one each, as on a GPU cluster) and runs
them on the CPU with one torch thread each. Items per hour counts the whole batch (the workers' start included);
"steady" counts from the last worker's start to the end. The driver's cost per item is the batch's time from the
last worker ready to the end, less the stand-in's known work, per item a worker ran; the goal is under 50 ms and
under 1 % of an item's time with full-size models (the paper pipeline on one H100: about 15 s an item).
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
FULL_SIZE_ITEM_SECONDS = 15.0


def _items(folder: Path, n: int, meshes: Path):
    from comfyui_genesistex.headless import runs

    folder.mkdir(parents=True)
    for name in ("ico4uv.obj", "ico4uv.mtl", "spot.obj"):
        shutil.copy(meshes / name, folder / name)
    rows = [f"{('ico4uv.obj', 'spot.obj')[k % 2]},item {k},{k}" for k in range(n)]
    (folder / "items.csv").write_text("mesh,prompt,seed\n" + "\n".join(rows) + "\n")
    return runs.batch_items(None, str(folder / "items.csv"))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--items", type=int, default=8, help="items per batch (default 8)")
    parser.add_argument("--comfyui", default=str(REPO / ".host" / "comfyui"), help="ComfyUI installation")
    parser.add_argument("--meshes", default=str(REPO.parent / "shared" / "meshes"))
    parser.add_argument("--steps", type=int, default=8, help="sampling steps of the tiny-model items (default 8)")
    parser.add_argument("--stand-in-seconds", type=float, default=0.5, help="the stand-in item's time (0.5 s)")
    parser.add_argument("--stand-in-items", type=int, default=40, help="items of the stand-in batch (default 40)")
    parser.add_argument("--quick", action="store_true", help="4 items, 10 stand-in items (a smoke run)")
    args = parser.parse_args(argv)
    if args.quick:
        args.items, args.stand_in_items = 4, 10
    try:
        import ray
    except ImportError:
        sys.exit("bench_ray needs Ray: pip install -e '.[ray]'")
    from comfyui_genesistex.headless import cluster
    from comfyui_genesistex.headless.engine import HostOptions
    from comfyui_genesistex.headless.testing.stand_in_worker import stand_in_worker
    from comfyui_genesistex.headless.workflows import Overrides

    ray.init(num_cpus=2, num_gpus=2, object_store_memory=80 * 2**20, include_dashboard=False, log_to_driver=False,
             logging_level="WARNING")
    work = Path(tempfile.mkdtemp(prefix="bench_ray_"))
    overrides = Overrides(steps=args.steps, view_size=128, texture_size=256)
    options = HostOptions(cpu=True, threads=1)
    rows = []
    try:
        items = _items(work / "items", args.items, Path(args.meshes))
        for n in (1, 2):
            batch = cluster.RayBatch(None, args.comfyui, "genesistex_fast_preview", items, overrides,
                                     work / f"out{n}", tiny_models=True, workers=n, host_options=options,
                                     log=lambda text: None)
            t0 = time.perf_counter()
            report = batch.run()
            total = time.perf_counter() - t0
            if len(report.done) != len(items):
                sys.exit(f"{n} worker(s): {len(report.done)} of {len(items)} items done: {report.failed}")
            ready = max(batch.ready_seconds)
            rows.append((n, total, batch.first_done_seconds, ready, len(items) * 3600 / total,
                         len(items) * 3600 / (total - ready)))

        stand_in = stand_in_worker(args.stand_in_seconds)
        d = args.stand_in_seconds
        over = []
        for n in (1, 2):
            s_items = _items(work / f"stand_in_items{n}", args.stand_in_items, Path(args.meshes))
            batch = cluster.RayBatch(None, args.comfyui, "genesistex_fast_preview", s_items, overrides,
                                     work / f"stand_in{n}", workers=n, log=lambda text: None, worker_class=stand_in)
            t0 = time.perf_counter()
            report = batch.run()
            total = time.perf_counter() - t0
            assert len(report.done) == len(s_items), report.failed
            per_worker = math.ceil(len(s_items) / n)
            cost = (total - max(batch.ready_seconds) - per_worker * d) / per_worker
            over.append((n, len(s_items), total, max(batch.ready_seconds), cost))
    finally:
        ray.shutdown()
        shutil.rmtree(work, ignore_errors=True)

    print(f"\nbatch --ray on this machine (local cluster, tiny models, genesistex_fast_preview, {args.items} items, "
          f"{args.steps} steps, 128² views, 256² texture, CPU, one torch thread per worker)\n")
    print("| workers | batch s | first item done s | last worker ready s | items/hour | items/hour steady |")
    print("|---|---|---|---|---|---|")
    for n, total, first, ready, per_hour, steady in rows:
        print(f"| {n} | {total:.1f} | {first:.1f} | {ready:.1f} | {per_hour:.0f} | {steady:.0f} |")
    print(f"\nthe driver's own cost per item (stand-in worker, {d:g} s an item)\n")
    print("| workers | items | batch s | workers ready s | driver cost per item ms | of a 15 s full-size item |")
    print("|---|---|---|---|---|---|")
    for n, count, total, ready, cost in over:
        print(f"| {n} | {count} | {total:.2f} | {ready:.2f} | {cost * 1000:.1f} | "
              f"{100 * cost / FULL_SIZE_ITEM_SECONDS:.2f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
