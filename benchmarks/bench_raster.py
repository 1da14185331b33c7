"""Rasterizer benchmark (issue 42): our exact pure-torch rasterizer (face ids + depth + perspective-correct
barycentrics, :func:`gtex_core.render.raster.rasterize_view`) against OpenGL through Mesa's llvmpipe (``moderngl``,
a benchmark-only dependency: ``pip install .[bench]``), on the same meshes and cameras. Prints one Markdown table.

    python benchmarks/bench_raster.py [--sizes 512,1024] [--repeat 5] [--threads N]

Meshes: spot (5.9k faces, normalised as Load Mesh does), the bunny subdivided once (65k) and spot subdivided
twice (94k), both scaled into the unit sphere; cameras: the paper's four sampling views. Ours: the fastest of
``--repeat`` runs of ``rasterize_view`` (projection included), seconds per view. llvmpipe: the same projected
vertices drawn into an integer face-id target and a 32-bit depth buffer, both read back (``glFinish`` included),
the fastest run per view; the geometry goes to the GPU once per view, as ours projects once per view. Also the
share of foreground pixels whose face id differs (at edges shared by two faces the two rules may pick either).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
MESHES = REPO.parent / "shared" / "meshes"

VERTEX = """
#version 330
in vec4 clip;
void main() { gl_Position = clip; }
"""
FRAGMENT = """
#version 330
out int face;
void main() { face = gl_PrimitiveID; }
"""


def _meshes():
    import torch
    import trimesh

    from comfyui_genesistex.gtex_core import loading

    out = [("spot 5.9k", loading.load_mesh(str(MESHES / "spot.obj")))]
    for name, source, times in (("bunny x4", "trimesh-bunny.ply", 1), ("spot x16", "spot.obj", 2)):
        m = trimesh.load(str(MESHES / source), force="mesh", process=False)
        v, f = m.vertices, m.faces
        for _ in range(times):
            v, f = trimesh.remesh.subdivide(v, f)
        verts = torch.as_tensor(v, dtype=torch.float32)
        centre = (verts.max(0).values + verts.min(0).values) / 2
        verts = (verts - centre) / (verts - centre).norm(dim=1).max()
        out.append((f"{name} {len(f) / 1000:.0f}k", (verts, torch.as_tensor(f, dtype=torch.int64))))
    return out


def _geometry(mesh):
    if isinstance(mesh, tuple):
        return mesh
    return mesh.vertices, mesh.faces


def _timed(fn, repeat: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)  # the fastest of the runs: this machine's noise only ever adds time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="512,1024")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args(argv)
    try:
        import moderngl
    except ImportError:
        print("bench_raster needs moderngl for the OpenGL side (a benchmark-only dependency): pip install '.[bench]' "
              "(or moderngl)")
        return 2
    import numpy as np
    import torch

    from comfyui_genesistex.gtex_core.render import raster
    from comfyui_genesistex.gtex_core.render.cameras import PAPER_SAMPLING, make_camera_set

    if args.threads:
        torch.set_num_threads(args.threads)
    ctx = moderngl.create_standalone_context(backend="egl")
    program = ctx.program(vertex_shader=VERTEX, fragment_shader=FRAGMENT)
    print(f"OpenGL: {ctx.info['GL_RENDERER']}; torch threads {torch.get_num_threads()}")
    print()
    print("| mesh | size | ours s / view | llvmpipe s / view | ratio | face ids differing |")
    print("|---|---|---|---|---|---|")
    for name, mesh in _meshes():
        verts, faces = _geometry(mesh)
        index = ctx.buffer(faces.to(torch.int32).numpy().tobytes())
        for size in (int(s) for s in args.sizes.split(",")):
            cams = make_camera_set(PAPER_SAMPLING, size, size)
            fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((size, size), components=1, dtype="i4")],
                                  depth_attachment=ctx.depth_renderbuffer((size, size)))
            ours_t, gl_t, differing = [], [], []
            for cam in cams:
                frags = raster.rasterize_view(verts, faces, cam, size, size)
                ours_t.append(_timed(lambda cam=cam: raster.rasterize_view(verts, faces, cam, size, size),
                                     args.repeat))

                def draw(cam=cam):
                    xy, depth = cam.project(verts.double(), size, size)
                    # pixel coordinates (row 0 at the top) -> clip space with w = depth (perspective-correct)
                    ndc_x = xy[:, 0] / size * 2 - 1
                    ndc_y = 1 - xy[:, 1] / size * 2
                    d = depth.clamp_min(1e-6)
                    near, far = float(d.min()) * 0.5, float(d.max()) * 2
                    ndc_z = (1 / near - 1 / d) / (1 / near - 1 / far) * 2 - 1
                    clip = torch.stack([ndc_x * d, ndc_y * d, ndc_z * d, d], 1).float().numpy()
                    vbo = ctx.buffer(clip.tobytes())
                    vao = ctx.vertex_array(program, [(vbo, "4f", "clip")], index_buffer=index, index_element_size=4)
                    fbo.use()
                    ctx.enable(moderngl.DEPTH_TEST)
                    fbo.clear(depth=1.0)
                    ctx.clear(-1.0)  # the face-id target: -1 = background
                    vao.render(moderngl.TRIANGLES)
                    ids = np.frombuffer(fbo.read(components=1, dtype="i4"), dtype=np.int32)
                    zbuf = np.frombuffer(fbo.read(attachment=-1, dtype="f4"), dtype=np.float32)
                    ctx.finish()
                    vao.release()
                    vbo.release()
                    return ids.reshape(size, size)[::-1], zbuf

                gl_t.append(_timed(draw, args.repeat))
                ids = torch.from_numpy(draw()[0].copy()).long()
                ours = frags.face_id
                fg = (ours >= 0) | (ids >= 0)
                differing.append(float(((ours != ids) & fg).sum()) / max(1, int(fg.sum())))
            o, g = statistics.mean(ours_t), statistics.mean(gl_t)
            print(f"| {name} | {size}² | {o:.4f} | {g:.4f} | {o / g:.1f}x | {statistics.mean(differing):.2%} |")
            sys.stdout.flush()
            fbo.release()
        index.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
