"""Material channels through the host: views rendered by GTexRenderViews baked back by GTexBakeViews (the mesh's
own colour, its camera-space normals as a tangent-space map, a data channel with the views' masks) and written by
Export GLB as base colour, normal and metallic-roughness maps: valid glTF, wired by Blender's importer."""

from __future__ import annotations

import gltf_clients
import torch

from comfyui_genesistex.headless.workflows import Output, PromptBuilder


def material_prompt(host) -> dict:
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    mesh = g.add("mesh", "GTexLoadMesh", mesh_file="3d/Duck.glb")
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, mode="keep_if_valid", texture_size=128, padding=2)
    cams = g.add("cams", "GTexCameraSet", preset="custom", elevations="0, 0, 0, 0, 60, -45",
                 azimuths="0, 90, 180, 270, 0, 0", width=128, height=128)
    g.add("views", "GTexRenderViews", mesh=uv, cameras=cams, background=1.0)
    colour = g.add("colour", "GTexBakeViews", mesh=uv, cameras=cams, images=Output("views", 3), channel="colour",
                   texture_size=128, fill_unseen=True)
    normal = g.add("normal", "GTexBakeViews", mesh=uv, cameras=cams, images=Output("views", 1),
                   channel="normal_camera", texture_size=128, fill_unseen=True)
    rough = g.add("rough", "GTexBakeViews", mesh=uv, cameras=cams, images=Output("views", 0), channel="data",
                  texture_size=128, fill_unseen=True, masks=Output("views", 2))
    g.add("export", "GTexExportGLB", mesh=uv, texture=colour, filename_prefix="GenesisTex/material", fill_gutters=True,
          also_obj=False, save_metadata=False, normal=normal, metallic_roughness=rough)
    g.add("sink_colour", "GTexTestSink", value=colour)
    g.add("sink_normal", "GTexTestSink", value=normal)
    return g.prompt()


def test_baked_channels_come_back_as_a_material(plugin_host, inputs):
    r = plugin_host.run_prompt(material_prompt(plugin_host))
    colour, coverage = r.output("colour", 0), r.output("colour", 1)
    normal = r.output("normal", 0)
    assert colour.shape == (1, 128, 128, 3) and coverage.shape == (1, 128, 128)
    assert float(coverage.mean()) > 0.3
    # the mesh's own normals seen by the views: a flat tangent-space map (z up) on the covered texels
    z = (normal[0] * 2 - 1)[coverage[0] > 0.5][:, 2]
    assert float(z.mean()) > 0.97
    glb = plugin_host.output_dir / r.output("export", 0)
    report = r.output("export", 1)
    assert report.startswith("written back into Duck.glb") and "metallic_roughness, normal" in report
    gltf_clients.assert_valid(glb)
    seen = gltf_clients.blender_import(glb)
    [inputs_] = [m["shader_inputs"] for m in seen["meshes"].values()]
    [wired] = inputs_.values()
    assert wired["Normal"] == "NORMAL_MAP" and wired["Roughness"] and wired["Metallic"]
    assert torch.isfinite(colour).all()
