"""Items per minute of ``batch`` in process, and over 1 and 2 local ComfyUI servers (``--server``); prints a table.

    python benchmarks/bench_remote.py [--items N] [--threads T]

Tiny models on the CPU, the fast-preview workflow at 128² views, 2 steps, 256² texture, so the numbers measure the
batch machinery (upload, queue, follow, download) against the in-process engine, not a GPU. The servers are the
test host's main.py (``headless/testing/comfy_servers.py``) with ``--cpu``; on a machine with few cores two CPU
servers share the same cores, so the second server shows the overlap of one item's HTTP work with another's
compute, not a second GPU.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--items", type=int, default=6)
    parser.add_argument("--threads", type=int, default=0, help="torch threads per server process (0: default)")
    args = parser.parse_args()

    from comfyui_genesistex.headless import remote, runs
    from comfyui_genesistex.headless.engine import find_comfyui_path
    from comfyui_genesistex.headless.testing import comfy_servers
    from comfyui_genesistex.headless.workflows import Overrides

    comfy = find_comfyui_path()
    meshes = REPO.parent / "shared" / "meshes"
    work = Path(tempfile.mkdtemp(prefix="gtex_bench_remote_"))
    table = work / "items.csv"
    for name in ("ico4uv.obj", "ico4uv.mtl"):
        shutil.copy(meshes / name, work / name)
    table.write_text("mesh,prompt,seed\n" + "".join(f"ico4uv.obj,item {k},{k}\n" for k in range(args.items)))
    items = runs.batch_items(None, str(table))
    ov = Overrides(steps=2, view_size=128, texture_size=256)
    if args.threads:
        os.environ["OMP_NUM_THREADS"] = str(args.threads)
    rows = []

    t0 = time.perf_counter()
    report = runs.run_batch(comfy, "genesistex_fast_preview", items, ov, work / "in_process", tiny_models=True)
    rows.append(("in process, engine start included", len(report.done), time.perf_counter() - t0))
    warm = [runs.BatchItem(i.mesh, f"{i.prompt} again", None, i.seed) for i in items]
    t0 = time.perf_counter()
    report = runs.run_batch(comfy, "genesistex_fast_preview", warm, ov, work / "in_process", tiny_models=True)
    rows.append(("in process, engine running", len(report.done), time.perf_counter() - t0))

    with comfy_servers.comfy_servers([work / "server_a", work / "server_b"], comfy) as (a, b):
        for s in (a, b):  # each server loads its models and nodes once, untimed (a running server's state)
            remote.RemoteBatch([remote.Server(s.url)], "genesistex_fast_preview", items[:1], ov, work / "warm",
                               tiny_models=True, log=lambda text: None).run()
            shutil.rmtree(work / "warm")
        for label, servers, follow in (("1 server, /history polled", [a], False), ("1 server, /ws", [a], True),
                                       ("2 servers, /ws", [a, b], True)):
            t0 = time.perf_counter()
            run = remote.RemoteBatch([remote.Server(s.url) for s in servers], "genesistex_fast_preview", items, ov,
                                     work / label.replace(" ", "_").replace(",", "").replace("/", ""),
                                     tiny_models=True, log=lambda text: None, follow_events=follow)
            report = run.run()
            rows.append((f"--server x {len(servers)} ({label.split(', ')[1]})", len(report.done),
                         time.perf_counter() - t0))

    base = rows[1][2] / max(1, rows[1][1])  # the running engine: what a server is
    print(f"| batch ({args.items} items, tiny models, CPU) | done | seconds | items / min | s / item | "
          "vs in process (running) per item |")
    print("|---|---|---|---|---|---|")
    for label, done, secs in rows:
        per = secs / max(1, done)
        print(f"| {label} | {done} | {secs:.1f} | {60 * done / secs:.1f} | {per:.1f} | {per - base:+.1f} s |")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
