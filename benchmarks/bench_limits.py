"""Memory estimates (gtex_core/support/memory_estimate.py) against measured peaks; prints a Markdown table.

    python benchmarks/bench_limits.py [--quick]

Each row runs in a process of its own: the sampler's geometry work (full-size views, latent views, the bake and
the fill of unpainted texels) on a real mesh with random view images, and its peak RSS over the mesh already
loaded (``VmHWM`` after ``/proc/self/clear_refs``, Linux). The estimate must not be below the peak (the check would
let through a run that cannot fit) and should not be far above it (it would refuse runs that fit).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"

CONFIGS = [  # mesh, views, view size, latent texture size, texture size
    ("spot.obj", 4, 512, 256, 1024),
    ("spot.obj", 8, 512, 256, 1024),
    ("spot.obj", 4, 1024, 512, 1024),
    ("spot.obj", 16, 256, 256, 1024),
    ("spot.obj", 4, 512, 1024, 1024),
    ("spot.obj", 4, 512, 256, 2048),
    ("trimesh-bunny.ply", 4, 512, 256, 1024),
    ("trimesh-bunny.ply", 8, 512, 256, 2048),
]
QUICK = CONFIGS[:2]

_CHILD = r"""
import json, sys
from pathlib import Path
import torch
torch.set_num_threads(1)
from comfyui_genesistex.gtex_core import loading as gm, render as gr, uv as guv
from comfyui_genesistex.gtex_core.diffusion import sampling as gs
from comfyui_genesistex.gtex_core.render import cameras as gc
from comfyui_genesistex.gtex_core.uv import fill as gf

def kb(field):
    return next(int(l.split()[1]) for l in Path("/proc/self/status").read_text().splitlines()
                if l.startswith(field + ":"))

path, n, size, lt, tsize = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
mesh = guv.xatlas_unwrap(gm.load_mesh(path), guv.UnwrapOptions(tsize))
cams = gc.make_camera_set([(0, 360 * k / n) for k in range(n)], size, size)
images = torch.rand(n, size, size, 3)
Path("/proc/self/clear_refs").write_text("5")
base = kb("VmRSS")
full = gr.render_geometry(mesh, cams)
latent = gs.build_latent_views(mesh, cams, lt, full_views=full)
texture, coverage = gr.bake_views(mesh, cams, images, tsize, views=full)
texture = gf.fill_unpainted(mesh, texture, coverage)
print(json.dumps({"peak": (kb("VmHWM") - base) * 1024, "faces": mesh.num_faces}))
"""


def measure(mesh: str, n: int, size: int, lt: int, tsize: int) -> dict:
    """Peak bytes of the sampler's geometry work for one configuration, in a fresh process."""
    out = subprocess.run([sys.executable, "-c", _CHILD, str(MESHES / mesh), str(n), str(size),
                          str(lt), str(tsize)], capture_output=True, text=True, check=True, timeout=1200)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two rows only")
    args = parser.parse_args()
    from comfyui_genesistex.gtex_core.support import memory_estimate as gmem

    print("| mesh (faces) | views | view | latent tex | texture | measured peak | estimate | estimate / peak |")
    print("|---|---|---|---|---|---|---|---|")
    for mesh, n, size, lt, tsize in QUICK if args.quick else CONFIGS:
        got = measure(mesh, n, size, lt, tsize)
        est = gmem.sampler_bytes(n, size, lt, tsize)
        print(f"| {mesh} ({got['faces']}) | {n} | {size}² | {lt}² | {tsize}² | {got['peak'] / 2**20:.0f} MB | "
              f"{est / 2**20:.0f} MB | {est / got['peak']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
