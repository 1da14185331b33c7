"""Scene export: one shared atlas vs one texture per object; prints a table.

Scenes (built as the tests build them, ``headless/testing/scene_files.py``): the CesiumMilkTruck-like GLB with its
own UVs in one shared image (5 objects, 4 geometries, the wheels instanced), the same truck unwrapped by xatlas
(instances made unique), and a multi-object OBJ (two objects and a group in one texture). The atlas is a real
photograph (``fuze uv.jpg`` from ../shared/meshes) resized to the texture size.

    python benchmarks/bench_scene_export.py [--texture-size 1024] [--samples 20000]

Columns: GLB nodes / meshes / images, texels of all images, the colour difference between the exported object
textures and the atlas at random surface points (8-bit, mean and 99th percentile; 0 for the atlas itself), the
export time and the GLB's size.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _surface_error(mesh, atlas, objects, samples: int, seed: int = 0):
    """Colour differences (8-bit) between each object's texture and the atlas at random points of its faces."""
    import torch

    from comfyui_genesistex.gtex_core import render as grender

    g = torch.Generator().manual_seed(seed)
    diffs = []
    per_face = max(1, samples // max(1, int(mesh.texel_faces.numel())))
    for part, obj in objects.items():
        face_ids = (mesh.scene.face_part == part).nonzero().squeeze(1)
        bary = torch.rand((len(face_ids), per_face, 3), generator=g, dtype=torch.float64)
        bary = bary / bary.sum(dim=-1, keepdim=True)
        old = (bary[..., None] * mesh.uvs[mesh.faces[face_ids]].double()[:, None]).sum(dim=-2)
        new = (bary[..., None] * torch.from_numpy(obj.uvs[obj.faces])[:, None]).sum(dim=-2)
        a = grender.sample_texture(atlas, old.float())
        b = grender.sample_texture(obj.texture, new.float())
        diffs.append((a - b).abs().amax(dim=-1).reshape(-1) * 255.0)
    return torch.cat(diffs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--texture-size", type=int, default=1024)
    parser.add_argument("--samples", type=int, default=20000)
    args = parser.parse_args()

    import torch
    from PIL import Image

    from comfyui_genesistex.gtex_core import export as gexport
    from comfyui_genesistex.gtex_core import loading as gloading
    from comfyui_genesistex.gtex_core import uv as guv
    from comfyui_genesistex.gtex_core.uv import object_textures as gobj
    from comfyui_genesistex.headless.testing import scene_files

    t = args.texture_size
    photo = Image.open(REPO.parent / "shared" / "meshes" / "fuze uv.jpg").convert("RGB").resize((t, t))
    atlas = torch.from_numpy(__import__("numpy").asarray(photo, dtype="float32") / 255.0)
    work = Path(tempfile.mkdtemp(prefix="gtex_bench_scene_"))
    scene_files.truck_glb(work / "truck.glb", textured=True)
    truck = gloading.load_mesh(str(work / "truck.glb"))
    scenes = [
        ("truck, own UVs (wheels instanced)", truck),
        ("truck, xatlas unwrap", guv.xatlas_unwrap(truck, guv.UnwrapOptions(texture_size=t, padding=4))),
        ("OBJ objects + group, own UVs", gloading.load_mesh(str(work / scene_files.objects_obj(work)))),
    ]
    print("| scene | textures | nodes | meshes | images | texels | colour diff mean / p99 (8-bit) | export s | "
          "GLB KB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, mesh in scenes:
        for per_object in (False, True):
            start = time.perf_counter()
            data = gexport.glb_bytes(mesh, atlas, per_object=per_object)
            seconds = time.perf_counter() - start
            tree = scene_files.glb_json(data)
            if per_object:
                objects = gobj.split_textures(mesh, atlas)
                texels = sum(int(o.texture.shape[0] * o.texture.shape[1]) for o in objects.values())
                err = _surface_error(mesh, atlas, objects, args.samples)
                diff = f"{float(err.mean()):.2f} / {float(err.quantile(0.99)):.2f}"
            else:
                texels, diff = t * t, "0 / 0"
            print(f"| {name} | {'one per object' if per_object else 'one atlas'} | {len(tree['nodes'])} | "
                  f"{len(tree['meshes'])} | {len(tree['images'])} | {texels} | {diff} | {seconds:.2f} | "
                  f"{len(data) / 1024:.0f} |")


if __name__ == "__main__":
    main()
