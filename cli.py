"""Command line: ``python -m comfyui_genesistex demo`` (more commands arrive with the sampler and workflows)."""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

import torch

from .gtex_core import cameras as gcam
from .gtex_core import export as gexport
from .gtex_core import mesh as gmesh
from .gtex_core import render as grender
from .gtex_core import uv as guv

DEMO_MESH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "examples", "spot.obj")


def _save_png(image: torch.Tensor, path: str) -> None:
    from PIL import Image

    arr = (image.clamp(0, 1).numpy() * 255 + 0.5).astype("uint8")
    with open(path, "xb") as fh:  # never overwrite
        Image.fromarray(arr).save(fh, format="PNG")


def run_demo(mesh_path: str, out_dir: str, texture_size: int = 1024, view_size: int = 512) -> dict:
    """The geometry pipeline on one mesh: load, UVs, the paper's sampling cameras, render, bake the views'
    normal colours into the texture with R^-1 and the softmax merge, fill gutters, export GLB, render the result
    from the img2img cameras. Returns the written paths."""
    t0 = time.perf_counter()
    mesh = gmesh.load_mesh(mesh_path)
    mesh, uv_report = guv.ensure_uvs(mesh, "keep", guv.UnwrapOptions(texture_size=texture_size))
    print(f"mesh: {mesh.describe()}\nuv:   {uv_report}")
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, view_size, view_size, name="sampling")
    views = grender.render_geometry(mesh, cams)
    texels = grender.texel_geometry(mesh, texture_size)
    tviews = grender.texel_views(texels, views)
    # World-space normal colours seen by each view, baked back into texture space and merged.
    per_view = torch.stack([grender.inverse_render((v.normal + 1) * 0.5 * v.mask[..., None], tv)
                            for v, tv in zip(views, tviews)])
    texture, coverage = grender.merge_textures(per_view, tviews, temperature=0.1)
    charts = texels.mask
    print(f"bake: {float(coverage.sum() / charts.sum()):.1%} of chart texels seen by the {len(cams)} sampling views")
    texture = guv.fill_gutters(texture, coverage & charts)
    os.makedirs(out_dir, exist_ok=True)
    res = gexport.export_mesh(mesh, texture, out_dir, "demo/spot")
    # Render the exported result from the 8 img2img cameras: textured row above depth-hint row.
    check = gcam.make_camera_set(gcam.PAPER_IMG2IMG, 256, 256, name="img2img")
    maps = grender.render_view_maps(mesh, check, texture)
    strip = torch.cat([torch.cat(list(maps.color), dim=1),
                       torch.cat(list(maps.depth[..., None].expand(-1, -1, -1, 3)), dim=1)], dim=0)
    png = os.path.splitext(res.paths[0])[0] + "views.png"
    _save_png(strip, png)
    print(f"glb:  {res.paths[0]}\npng:  {png}\ndone in {time.perf_counter() - t0:.1f} s")
    print("note: this demo bakes geometry colours; generated textures come from the GenesisTex nodes in ComfyUI.")
    return {"glb": res.paths[0], "png": png}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m comfyui_genesistex", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the geometry pipeline on the bundled demo mesh (no models needed)")
    demo.add_argument("--mesh", default=DEMO_MESH, help="mesh file (default: the bundled spot.obj)")
    demo.add_argument("--out", default="genesistex-output", help="output folder (files are never overwritten)")
    demo.add_argument("--texture-size", type=int, default=1024)
    demo.add_argument("--view-size", type=int, default=512)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        run_demo(args.mesh, args.out, args.texture_size, args.view_size)
    except (gmesh.MeshError, gcam.CameraError, guv.UVError, grender.RenderError, gexport.ExportError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
