"""Geometry-engine benchmark: prints a Markdown table.

    python benchmarks/bench_geometry.py [--meshes DIR] [--device cpu|cuda] [--repeat 3]

Per mesh (run in its own process so peak memory is per mesh): xatlas unwrap (skipped when the mesh's own UVs are
valid), UV-space rasterization (TexelGeometry, once per mesh and texture size), rasterization per view at 512² and
1024², R (texture -> view) per view, R^-1 per view at T = 1024 and 2048 split into the once-per-run texel
visibility setup and the per-step resampling, and the process's peak resident memory.
The ~70k-face scanned mesh is the Stanford bunny scan (16k faces) subdivided once (65k faces).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import time

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(HERE)
DEFAULT_MESHES = os.path.join(os.path.dirname(REPO), "shared", "meshes")


def _timed(fn, repeat):
    fn()  # warm-up
    t = time.perf_counter()
    for _ in range(repeat):
        out = fn()
    return (time.perf_counter() - t) / repeat, out


def bench_one(spec, device, repeat, queue):
    import torch

    from comfyui_genesistex.gtex_core import geometry as mesh
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import render, uv
    from comfyui_genesistex.gtex_core.render import cameras, raster

    name, path = spec
    if path.startswith("subdivided:"):
        import trimesh

        base = gloading.load_mesh(path.split(":", 1)[1])
        tm = trimesh.Trimesh(base.vertices.numpy(), base.faces.numpy(), process=False).subdivide()
        m = mesh.mesh_from_arrays(tm.vertices, tm.faces, source=name)
    else:
        m = gloading.load_mesh(path)
    row = {"mesh": name, "faces": m.num_faces}
    check = uv.check_existing_uvs(m)
    if check.valid:
        row["xatlas"] = "own UVs"
    else:
        t = time.perf_counter()
        m = uv.xatlas_unwrap(m, uv.UnwrapOptions(texture_size=1024))
        row["xatlas"] = f"{time.perf_counter() - t:.2f}"
    m = m.replace(vertices=m.vertices.to(device), faces=m.faces.to(device))
    for res in (512, 1024):
        cams = cameras.make_camera_set(cameras.PAPER_SAMPLING, res, res)

        def rast():
            for c in cams:
                raster.rasterize_view(m.vertices, m.faces, c, res, res)
            if device == "cuda":
                torch.cuda.synchronize()

        row[f"raster {res}"] = _timed(rast, repeat)[0] / len(cams)
    cams = cameras.make_camera_set(cameras.PAPER_SAMPLING, 512, 512)
    views = render.render_geometry(m.replace(vertices=m.vertices.cpu(), faces=m.faces.cpu(),
                                             uvs=m.uvs.cpu()), cams)
    tex = torch.rand(1024, 1024, 3)
    row["R"] = _timed(lambda: [render.render_texture(v, tex) for v in views], repeat)[0] / len(views)
    mc = m.replace(vertices=m.vertices.cpu(), faces=m.faces.cpu(), uvs=m.uvs.cpu())
    latent = torch.rand(64, 64, 4)  # R^-1 inside the sampler resamples 1/8-resolution latents
    image = torch.rand(512, 512, 3)
    for T in (1024, 2048):
        render.TEXEL_CACHE.clear()
        t = time.perf_counter()
        texels = render.texel_geometry(mc, T)
        row[f"UV raster {T}"] = time.perf_counter() - t
        row[f"R^-1 setup {T}"], tviews = _timed(lambda: render.texel_views(texels, views), 1)
        row[f"R^-1 setup {T}"] /= len(views)
        row[f"R^-1 {T}"] = _timed(lambda: [render.inverse_render(image, tv) for tv in tviews], repeat)[0] / len(views)
        row[f"R^-1 latent {T}"] = _timed(lambda: [render.inverse_render(latent, tv) for tv in tviews],
                                         repeat)[0] / len(views)
    row["peak MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put(row)


COLUMNS = ["mesh", "faces", "xatlas", "UV raster 1024", "raster 512", "raster 1024", "R", "R^-1 setup 1024",
           "R^-1 1024", "R^-1 latent 1024", "UV raster 2048", "R^-1 setup 2048", "R^-1 2048", "R^-1 latent 2048",
           "peak MB"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--meshes", default=DEFAULT_MESHES)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    d = args.meshes
    specs = [
        ("spot", os.path.join(d, "spot.obj")),
        ("teapot", os.path.join(d, "teapot.obj")),
        ("fuze", os.path.join(d, "fuze.obj")),
        ("Duck", os.path.join(d, "Duck.glb")),
        ("bunny scan", os.path.join(d, "trimesh-bunny.ply")),
        ("bunny scan x4 (~70k)", "subdivided:" + os.path.join(d, "trimesh-bunny.ply")),
    ]
    ctx = mp.get_context("spawn")
    rows = []
    for spec in specs:
        q = ctx.Queue()
        p = ctx.Process(target=bench_one, args=(spec, args.device, args.repeat, q))
        p.start()
        rows.append(q.get())
        p.join()
    import torch

    print(f"torch {torch.__version__}, device {args.device}, threads {torch.get_num_threads()}, "
          f"views 512² (paper sampling set), times in seconds per view unless noted")
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for r in rows:
        cells = []
        for c in COLUMNS:
            v = r[c]
            cells.append(f"{v:.3f}" if isinstance(v, float) else str(v))
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
