"""Material Estimate and Normal Estimate through the host: tiny random-weight Marigold pipelines (intrinsics,
normals) written in diffusers' folder layout into models/marigold (nothing downloaded), listed in the nodes' combos,
run on rendered views; their outputs' shapes, ranges and channel order; then baked and exported as a material."""

from __future__ import annotations

import shutil
from pathlib import Path

import gltf_clients
import pytest
import torch

from comfyui_genesistex.headless.testing import tiny_marigold
from comfyui_genesistex.headless.workflows import Output, PromptBuilder

pytest.importorskip("diffusers", reason="the Material Estimate node's own dependency (pip install diffusers)")


@pytest.fixture(scope="module")
def marigold(plugin_host):
    """The tiny pipelines (appearance, lighting, normals) in the host's models/marigold; removed afterwards."""
    root = Path(plugin_host.comfy_path) / "models" / "marigold"
    made = []
    for kind in tiny_marigold.KINDS:
        target = root / f"gtex_tiny_{kind}"
        if target.exists():
            shutil.rmtree(target)
        tiny_marigold.write_tiny_marigold(target, kind)
        made.append(target)
    yield {p.name: p for p in made}
    for p in made:
        shutil.rmtree(p, ignore_errors=True)


def _prompt(host, model: str, normals: bool = False) -> dict:
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    mesh = g.add("mesh", "GTexLoadMesh", mesh_file="3d/Duck.glb")
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, mode="keep_if_valid", texture_size=128, padding=2)
    cams = g.add("cams", "GTexCameraSet", preset="custom", elevations="0, 0, 0, 0", azimuths="0, 90, 180, 270",
                 width=64, height=64)
    g.add("views", "GTexRenderViews", mesh=uv, cameras=cams, background=1.0)
    g.add("est", "GTexMaterialEstimate", model=model, images=Output("views", 3), steps=1, ensemble=1,
          processing_resolution=0, seed=1, precision="fp32")
    g.add("albedo", "GTexBakeViews", mesh=uv, cameras=cams, images=Output("est", 0), channel="colour",
          texture_size=128, fill_unseen=True)
    g.add("mr", "GTexBakeViews", mesh=uv, cameras=cams, images=Output("est", 1), channel="data", texture_size=128,
          fill_unseen=True, masks=Output("views", 2))
    g.add("export", "GTexExportGLB", mesh=uv, texture=Output("albedo", 0), filename_prefix="GenesisTex/pbr",
          fill_gutters=True, also_obj=False, save_metadata=False, metallic_roughness=Output("mr", 0))
    if normals:
        g.add("nest", "GTexNormalEstimate", model="gtex_tiny_normals", images=Output("views", 3), steps=1, ensemble=1,
              processing_resolution=0, seed=1, precision="fp32")
        g.add("nbake", "GTexBakeViews", mesh=uv, cameras=cams, images=Output("nest", 0), channel="normal_camera",
              texture_size=128, fill_unseen=True, masks=Output("views", 2))
        g.set("export", normal=Output("nbake", 0))
    g.add("sink", "GTexTestSink", value=Output("est", 0))
    return g.prompt()


def _valid_and_wired(glb) -> dict:
    """The GLB passes the validator; what feeds its one material's shader inputs in Blender."""
    gltf_clients.assert_valid(glb)
    [inputs_] = [m["shader_inputs"] for m in gltf_clients.blender_import(glb)["meshes"].values()]
    [wired] = inputs_.values()
    return wired


def test_the_folder_is_listed_in_the_combo(plugin_host, marigold):
    from comfyui_genesistex.nodes import estimate_nodes

    listed = estimate_nodes.GTexMaterialEstimate.INPUT_TYPES()["required"]["model"][0]
    assert set(marigold) <= set(listed)


def test_appearance_gives_albedo_and_packed_roughness_metallic(plugin_host, inputs, marigold):
    r = plugin_host.run_prompt(_prompt(plugin_host, "gtex_tiny_appearance"))
    albedo, mr, shading, info = (r.output("est", k) for k in range(4))
    assert albedo.shape == (4, 64, 64, 3) and mr.shape == (4, 64, 64, 3) and shading.shape == (4, 64, 64, 3)
    for t in (albedo, mr, shading):
        assert torch.isfinite(t).all() and float(t.min()) >= 0 and float(t.max()) <= 1
    assert float(mr[..., 0].abs().max()) == 0  # R unused (occlusion's place), G roughness, B metallic
    assert float(mr[..., 1].std()) > 0 and float(shading.min()) == 1.0
    assert "albedo, metallicity, roughness for 4 view(s)" in info and "model calls" in info
    wired = _valid_and_wired(plugin_host.output_dir / r.output("export", 0))
    assert wired["Roughness"] and wired["Metallic"]


def test_lighting_gives_albedo_and_shading(plugin_host, inputs, marigold):
    r = plugin_host.run_prompt(_prompt(plugin_host, "gtex_tiny_lighting"))
    albedo, mr, shading, info = (r.output("est", k) for k in range(4))
    assert albedo.shape == shading.shape == (4, 64, 64, 3)
    assert float(shading.flatten(1).max(1).values.min()) > 0.99  # up to scale: each view's peak is 1
    assert "no roughness/metallic" in info and float(mr[..., 1].min()) == 1.0 and float(mr[..., 2].max()) == 0.0


def test_normals_are_unit_camera_frame_normals_baked_into_a_normal_map(plugin_host, inputs, marigold):
    r = plugin_host.run_prompt(_prompt(plugin_host, "gtex_tiny_appearance", normals=True))
    normals, info = r.output("nest", 0), r.output("nest", 1)
    assert normals.shape == (4, 64, 64, 3) and float(normals.min()) >= 0 and float(normals.max()) <= 1
    assert torch.allclose((normals * 2 - 1).norm(dim=-1), torch.ones(4, 64, 64), atol=2e-3)
    assert "gtex_tiny_normals: normals for 4 view(s)" in info and "model calls" in info
    wired = _valid_and_wired(plugin_host.output_dir / r.output("export", 0))
    assert wired["Normal Map"] and wired["Roughness"]


def test_a_normals_folder_in_material_estimate_is_named(plugin_host, inputs, marigold):
    from comfyui_genesistex.headless.errors import PromptExecutionError

    with pytest.raises(PromptExecutionError, match="gtex_tiny_normals is a MarigoldNormalsPipeline, not a "
                                                   "MarigoldIntrinsicsPipeline; it is a normals model"):
        plugin_host.run_prompt(_prompt(plugin_host, "gtex_tiny_normals"))
