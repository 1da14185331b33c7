"""The PBR figure (issue 41): the base-colour-only result beside the PBR material, each rendered in Blender (Cycles)
under two lights.

A mesh is given a known material (albedo patches, roughness stripes, a metallic band, bumps in its normals). Its
views under one fixed light stand in for what a diffusion model paints (the light painted in): baked as the
colour, they are the base-colour-only result the paper workflow gives. The PBR result is the material path of the
shipped PBR workflow (Bake Views per channel into Export GLB's maps) with an oracle estimator that returns the true
per-view albedo, roughness/metallic and camera-frame normals, since Marigold's weights cannot be downloaded here:
the figure shows what the material path does with good estimates, not how good Marigold's are. Needs Blender's
``bpy`` (a test-only tool: ``.host/bpy``).

    python scripts/pbr_figure.py OUT.png [--mesh PATH] [--texture 512] [--views 512] [--samples 24] [--glb-dir D]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BLENDER_PYTHON = REPO / ".host" / "bpy" / "bin" / "python"
RENDER_SCRIPT = REPO / "scripts" / "blender_two_lights.py"
#: The light the stand-in views are painted under (world direction towards it).
PAINTED_LIGHT = (-0.5, 0.6, 0.6)


def true_material(texels, torch):
    """(T, T, 3) maps of the known material on the texel geometry: albedo (sRGB), metallic-roughness (glTF
    packing), world normals with bumps (0.5 + 0.5 n)."""
    p, n = texels.position.float(), texels.normal.float()
    patches = (torch.sin(5 * p[..., 0]) * torch.sin(4 * p[..., 1] + 1) * torch.sin(5 * p[..., 2] + 2)) > 0.05
    albedo = torch.where(patches[..., None], torch.tensor([0.85, 0.82, 0.76]), torch.tensor([0.55, 0.16, 0.10]))
    rough = torch.where(torch.sin(14 * p[..., 1]) > 0, 0.2, 0.75)
    metal = (p[..., 1] > 0.35).float()
    albedo = torch.where(metal[..., None] > 0, torch.tensor([0.92, 0.72, 0.35]), albedo)  # a gold band on top
    mr = torch.stack([torch.zeros_like(rough), rough, metal], -1)
    # bumps: the gradient of h = sin(30 x) sin(30 y) sin(30 z) / 30, its part along the surface taken off the normal
    k = 30.0
    s, c = torch.sin(k * p), torch.cos(k * p)
    grad = torch.stack([c[..., 0] * s[..., 1] * s[..., 2], s[..., 0] * c[..., 1] * s[..., 2],
                        s[..., 0] * s[..., 1] * c[..., 2]], -1) * 0.5
    grad = grad - n * (grad * n).sum(-1, keepdim=True)
    bumped = torch.nn.functional.normalize(n - grad, dim=-1)
    world = torch.where(texels.mask[..., None], bumped * 0.5 + 0.5, torch.tensor([0.5, 0.5, 1.0]))
    return albedo * texels.mask[..., None], mr * texels.mask[..., None], world


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("output")
    parser.add_argument("--mesh", default=str(REPO / "assets" / "spot.obj"))
    parser.add_argument("--texture", type=int, default=512)
    parser.add_argument("--views", type=int, default=512)
    parser.add_argument("--samples", type=int, default=24)
    parser.add_argument("--glb-dir", help="also keep the two GLBs here (to open in a viewer)")
    args = parser.parse_args(argv)

    import torch

    from comfyui_genesistex.gtex_core import export, loading, render, uv
    from comfyui_genesistex.gtex_core.refine import channels
    from comfyui_genesistex.gtex_core.render.cameras import PAPER_INPAINTING, make_camera_set

    size = args.texture
    mesh, _ = uv.ensure_uvs(loading.load_mesh(args.mesh), "xatlas", uv.UnwrapOptions(texture_size=size))
    texels = render.texel_geometry(mesh, size)
    albedo, mr, world = true_material(texels, torch)
    charts = uv.chart_mask(mesh, size, size)  # the gutters filled, as in any texture a renderer samples
    albedo, mr, world = (uv.fill_gutters(m, charts) for m in (albedo, mr, world))
    cams = make_camera_set(PAPER_INPAINTING, args.views, args.views)
    views = [render.view_geometry(mesh, c, args.views, args.views) for c in cams]
    light = torch.nn.functional.normalize(torch.tensor(PAINTED_LIGHT), dim=0)
    true_albedo, true_mr, true_normals, painted = [], [], [], []
    for cam, view in zip(cams, views):
        a = render.render_texture(view, albedo)
        n_world = torch.nn.functional.normalize(render.render_texture(view, world) * 2 - 1, dim=-1)
        right, up, forward = (b.float() for b in cam.basis())
        n_cam = torch.stack([n_world @ right, n_world @ up, -(n_world @ forward)], -1)
        shade = 0.15 + 0.85 * (n_world @ light).clamp_min(0)
        true_albedo.append(a)
        true_mr.append(render.render_texture(view, mr))
        true_normals.append((n_cam * 0.5 + 0.5) * view.mask[..., None])
        painted.append(channels.linear_to_srgb(channels.srgb_to_linear(a) * shade[..., None]))
    masks = torch.stack([v.mask.float() for v in views])

    def bake(images, kind):
        return channels.bake_channel(mesh, cams, torch.stack(images), size, kind, masks=masks, views=views)[0]

    # Export GLB fills the gutters between charts (fill_gutters on)
    lit = uv.fill_gutters(bake(painted, "colour"), charts)
    maps = {"metallic_roughness": uv.fill_gutters(bake(true_mr, "data"), charts),
            "normal": uv.fill_gutters(bake(true_normals, "normal_camera"), charts)}
    base = uv.fill_gutters(bake(true_albedo, "colour"), charts)
    with tempfile.TemporaryDirectory() as tmp:
        lit_glb = export.export_mesh(mesh, lit, tmp, "base_colour_only").paths[0]
        pbr_glb = export.export_mesh(mesh, base, tmp, "pbr", maps=maps).paths[0]
        frames = Path(tmp) / "frames"
        proc = subprocess.run([str(BLENDER_PYTHON), str(RENDER_SCRIPT), json.dumps(
            {"files": [lit_glb, pbr_glb], "out": str(frames), "samples": args.samples, "size": 384})],
            capture_output=True, text=True, timeout=3000)
        if proc.returncode != 0:
            sys.stderr.write(proc.stdout[-3000:] + proc.stderr[-3000:])
            return 1
        _compose(frames, Path(args.output))
        if args.glb_dir:
            import shutil

            Path(args.glb_dir).mkdir(parents=True, exist_ok=True)
            for glb in (lit_glb, pbr_glb):
                shutil.copy(glb, args.glb_dir)
    print(f"wrote {args.output}")
    return 0


def _compose(frames: Path, out: Path) -> None:
    """The four renders in a 2 x 2 grid with their labels: rows base colour only / PBR, columns light A / B."""
    from PIL import Image, ImageDraw, ImageFont

    tiles = [[Image.open(frames / f"{r}_{c}.png").convert("RGB") for c in range(2)] for r in range(2)]
    w, h = tiles[0][0].size
    label_w, label_h = 150, 28
    sheet = Image.new("RGB", (label_w + 2 * w, label_h + 2 * h), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    try:
        font = ImageFont.load_default(size=15)
    except TypeError:  # Pillow < 10.1: the bitmap font
        font = ImageFont.load_default()
    for c, text in enumerate(("light A: where the views were painted from", "light B: from the right, low")):
        draw.text((label_w + c * w + 8, 6), text, fill=(0, 0, 0), font=font)
    for r, text in enumerate(("base colour only\n(the light painted\nin: the paper\nworkflow)",
                              "PBR material\n(albedo, rough-\nness, metallic,\nnormal map)")):
        draw.multiline_text((8, label_h + r * h + h // 2 - 36), text, fill=(0, 0, 0), font=font)
        for c in range(2):
            sheet.paste(tiles[r][c], (label_w + c * w, label_h + r * h))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)


if __name__ == "__main__":
    sys.exit(main())
