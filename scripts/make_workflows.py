"""Write the shipped workflows into workflows/ (UI format) and workflows/api/ (API twins) from
headless/workflows/shipped.py.

    python scripts/make_workflows.py            # uses $GTEX_COMFYUI_PATH or .host/comfyui
    python scripts/make_workflows.py --check    # exit 1 when the files differ from what would be written
    python scripts/make_workflows.py --thumbnails   # also (re)write workflows/<name>.jpg and assets/icon.png
    python scripts/make_workflows.py --thumbnails --only genesistex_pbr_sd15   # one workflow's thumbnail

The node definitions (widget lists, sockets) come from the host's loaded nodes, so the files always match the code;
each UI workflow is also checked against them (``conversion.check_ui_workflow``, the frontend's view) before it is
written, so a builder bug never reaches a shipped file.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from comfyui_genesistex.headless.engine import HostOptions, start_host
from comfyui_genesistex.headless.workflows import conversion, shipped

OUT = Path(__file__).resolve().parents[1] / "workflows"
#: The Registry / Manager icon (pyproject's [tool.comfy] Icon): the paper workflow's picture, square, 400 px.
ICON = Path(__file__).resolve().parents[1] / "assets" / "icon.png"
ICON_SIZE = 400
ICON_WORKFLOW = "genesistex_paper_sd15"


def render_all(host) -> dict[str, str]:
    specs = conversion.node_specs(host.node_class_mappings)
    files = {}
    for name, (ui, api) in shipped.build_all(specs).items():
        problems = conversion.check_ui_workflow(ui, specs, machine_lists=shipped.MACHINE_LISTS)
        if problems:
            raise SystemExit(f"{name}: the built workflow disagrees with the node definitions:\n  "
                             + "\n  ".join(problems))
        files[f"{name}.json"] = json.dumps(ui, indent=2) + "\n"
        files[f"api/{name}.api.json"] = json.dumps(api, indent=2) + "\n"
    return files


def write_thumbnails(size: int = 384, only: set[str] | None = None) -> list[Path]:
    """``workflows/<name>.jpg`` for every shipped workflow: the bundled cow textured by the oracle pipeline with the
    workflow's stages (sampling only for the fast preview), its head three-quarters towards the camera. Real
    checkpoints paint from the prompt; the picture shows what the workflow's stages produce on a known texture."""
    from PIL import Image

    from comfyui_genesistex.gtex_core import DEMO_MESH
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import render as grender
    from comfyui_genesistex.gtex_core import uv as guv
    from comfyui_genesistex.gtex_core.evaluation import oracle
    from comfyui_genesistex.gtex_core.render import cameras as gcam

    mesh = oracle.evaluation_mesh(gloading.load_mesh(str(DEMO_MESH)))
    hero = gcam.make_camera_set([(15.0, 125.0)], size, size, name="thumbnail")
    icon_cams = gcam.make_camera_set([(15.0, 125.0)], ICON_SIZE, ICON_SIZE, name="icon")
    written = []
    for name, variant in shipped.VARIANTS.items():
        if only is not None and name not in only:
            continue
        config = oracle.PipelineConfig(view_size=256, texture_size=512, steps=20, inpainting=variant.refine,
                                       img2img=variant.refine, style_consistency=variant.style_consistency)
        if variant.edit:
            path = OUT / f"{name}.jpg"
            Image.fromarray(_edit_thumbnail(config, size), "RGB").save(path, quality=88)
            written.append(path)
            continue
        texture = oracle.run_pipeline(mesh, config).stages[-1].texture
        # as the exported GLB shows it: gutters filled, so filtering at chart edges does not draw dark seams
        texture = guv.fill_gutters(texture, guv.chart_mask(mesh, texture.shape[0], texture.shape[1]))
        for path, cams in ((OUT / f"{name}.jpg", hero), (ICON, icon_cams) if name == ICON_WORKFLOW else (None, None)):
            if path is None:
                continue
            image = grender.render_view_maps(mesh, cams, texture, 1.0).color[0]
            arr = (image.clamp(0, 1).numpy() * 255 + 0.5).astype("uint8")
            Image.fromarray(arr, "RGB").save(path, **({"quality": 88} if path.suffix == ".jpg" else {}))
            written.append(path)
    return written


def _edit_thumbnail(config, size: int):
    """The re-texture workflow's picture: its mesh (fuze.obj, with its own UVs and texture) with the workflow's
    region (the rectangle on the label side) repainted in blue and white stripes by the oracle pipeline, the rest
    kept."""
    import torch

    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import render as grender
    from comfyui_genesistex.gtex_core import uv as guv
    from comfyui_genesistex.gtex_core.evaluation import oracle
    from comfyui_genesistex.gtex_core.refine import edit as gedit
    from comfyui_genesistex.gtex_core.render import cameras as gcam

    textured = oracle.evaluation_mesh(gloading.load_mesh(str(Path(__file__).resolve().parents[2] / "shared" / "meshes"
                                                      / "fuze.obj")))
    t, v = config.texture_size, config.view_size
    own = oracle.ground_truth_texture(textured, t)
    drawn = torch.zeros(v, v)
    x, y, w, h = shipped.edit_stroke_pixels(v)
    drawn[y:y + h, x:x + w] = 1
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, v, v, name="sampling")
    charts = grender.texel_geometry(textured, t).mask
    mask = gedit.grow_and_feather(gedit.lift_view_mask(textured, cams[shipped.EDIT_VIEW], drawn, t), 2,
                                  6.0, charts)
    rows = torch.arange(t, dtype=torch.float32)[:, None].expand(t, t)
    stripes = torch.where((rows // 12) % 2 == 0, torch.tensor([0.1, 0.3, 0.9])[:, None, None],
                          torch.tensor([0.95, 0.95, 0.95])[:, None, None]).permute(1, 2, 0)
    truth = torch.where(mask[..., None] > 0, stripes, own)
    texture = oracle.run_pipeline(textured, config, truth, edit=oracle.EditInputs(own, mask)).stages[-1].texture
    texture = guv.fill_gutters(texture, charts)
    hero = gcam.make_camera_set([(20.0, 105.0)], size, size, name="thumbnail")
    image = grender.render_view_maps(textured, hero, texture, 1.0).color[0]
    return (image.clamp(0, 1).numpy() * 255 + 0.5).astype("uint8")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only compare with the files in workflows/")
    parser.add_argument("--thumbnails", action="store_true", help="also write the template thumbnails (.jpg)")
    parser.add_argument("--only", action="append", metavar="NAME",
                        help="with --thumbnails: only this workflow's (repeatable)")
    args = parser.parse_args(argv)
    if args.thumbnails and not args.check:
        for path in write_thumbnails(only=set(args.only) if args.only else None):
            print(f"wrote workflows/{path.name}")
    host = start_host(tempfile.mkdtemp(prefix="gtex_make_workflows_"), load_plugin=True, load_tiny_models=True,
                      options=HostOptions(cpu=True))
    files = render_all(host)
    stale = [n for n, text in files.items() if not (OUT / n).is_file() or (OUT / n).read_text() != text]
    if args.check:
        for n in stale:
            print(f"out of date: workflows/{n}")
        return 1 if stale else 0
    for n in stale:
        (OUT / n).parent.mkdir(parents=True, exist_ok=True)
        (OUT / n).write_text(files[n])
        print(f"wrote workflows/{n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
