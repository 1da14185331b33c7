"""Peak memory (RSS) of each shipped workflow with the tiny models on the CPU, per node; prints Markdown tables.

    python benchmarks/bench_memory.py [--workflows NAME ...] [--steps K]

Memory does not depend on the step count (every step allocates the same), so ``--steps 1`` (the default) keeps the
run short and the peaks those of a full run. The peak of each node comes from the kernel's high-water mark
(``VmHWM``), reset before each node through ``/proc/self/clear_refs`` (Linux).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field}")


def _reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5")


def measure(host, prompt) -> tuple[float, list[tuple[str, str, float, float]]]:
    """Run ``prompt``; return (peak GB of the whole run, [(node id, class, seconds, peak GB)])."""
    rows, current = [], {}
    overall = [0.0]

    def close():
        if current:
            peak = _status_kb("VmHWM") / 2**20
            overall[0] = max(overall[0], peak)
            nid = current["node"]
            rows.append((nid, prompt[nid]["class_type"], time.perf_counter() - current["t"], peak))
            current.clear()

    def listener(event, data):
        if event == "executing" and isinstance(data, dict):
            close()
            if data.get("node") is not None:
                _reset_peak()
                current.update(node=str(data["node"]), t=time.perf_counter())

    host.server.listeners.append(listener)
    try:
        _reset_peak()
        host.run_prompt(prompt)
        close()
    finally:
        host.server.listeners.remove(listener)
    return overall[0], rows


def main(argv=None) -> int:
    from comfyui_genesistex.headless import workflows
    from comfyui_genesistex.headless.engine import HostOptions, start_host

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workflows", nargs="*", default=list(workflows.shipped.VARIANTS))
    ap.add_argument("--steps", type=int, default=1)
    ap.add_argument("--top", type=int, default=4, help="nodes listed per workflow")
    args = ap.parse_args(argv)
    host = start_host(Path(tempfile.mkdtemp(prefix="gtex_bench_mem_")), load_plugin=True,
                             load_tiny_models=True, options=HostOptions(cpu=True))
    shutil.copy(MESHES / "spot.obj", host.input_dir / "spot.obj")
    summary, details = [], []
    for name in args.workflows:
        variant = workflows.shipped.VARIANTS[name]
        prompt = workflows.load_prompt(name, host)
        prompt = workflows.apply_overrides(prompt, workflows.Overrides(mesh="spot.obj", steps=args.steps))
        prompt = workflows.swap_loaders(prompt, variant.arch)
        print(f"{name} ...", file=sys.stderr, flush=True)
        t = time.perf_counter()
        peak, rows = measure(host, prompt)
        summary.append((name, variant.view_size, variant.texture_size, time.perf_counter() - t, peak))
        for nid, ctype, sec, gb in sorted(rows, key=lambda r: -r[3])[:args.top]:
            details.append((name, f"{ctype} ({nid})", sec, gb))
    print(f"{host.describe()}; tiny models, {args.steps} step(s), spot.obj")
    print("| workflow | views | texture | seconds | peak RSS |\n|---|---|---|---|---|")
    for name, v, tex, sec, gb in summary:
        print(f"| {name} | {v}² | {tex}² | {sec:.0f} | {gb:.2f} GB |")
    print("\n| workflow | node | seconds | peak RSS during the node |\n|---|---|---|---|")
    for name, node, sec, gb in details:
        print(f"| {name} | {node} | {sec:.1f} | {gb:.2f} GB |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
