"""Core MESH in and out in a real ComfyUI engine: GTexLoadMesh takes a connected MESH (UVs and texture kept),
GTexToCoreMesh hands our mesh and texture to core 3D nodes, and a core chain (VOXEL -> VoxelToMesh -> our
texturing nodes -> core SaveGLB) runs on hosts that have core's 3D nodes."""

from __future__ import annotations

import host_features
import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.headless.workflows import PromptBuilder


def _host_tells_linked_inputs(host) -> bool:
    """Whether the host passes ``input_types`` to VALIDATE_INPUTS (v0.3.x does; the March 2024 host does not)."""
    return "input_types" in (host.comfy_path / "execution.py").read_text(encoding="utf-8")


def round_trip_prompt(host, second_mesh_file):
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    src = g.add("1", "GTexLoadMesh")
    image = g.add("2", "LoadImage", image="fuze_texture.jpg")
    core = g.add("3", "GTexToCoreMesh", mesh=src[0], texture=image[0])
    back = g.add("4", "GTexLoadMesh", mesh=core[0])
    g.add("5", "GTexExportGLB", mesh=back[0], texture=image[0], filename_prefix="GenesisTex/core_round_trip")
    prompt = g.prompt()
    prompt["1"]["inputs"]["mesh_file"] = "3d/fuze.obj"
    prompt["4"]["inputs"]["mesh_file"] = second_mesh_file
    return prompt


def test_core_mesh_round_trip_keeps_uvs_texture_and_units(plugin_host, inputs):
    # Where the host tells linked inputs, the unused mesh_file of a loader with a connected MESH is not checked.
    unused = "3d/not_there.obj" if _host_tells_linked_inputs(plugin_host) else "3d/spot.obj"
    result = plugin_host.run_prompt(round_trip_prompt(plugin_host, unused))
    core_info, back_info = result.output("3", 1), result.output("4", 1)
    assert "UVs" in core_info and "texture" in core_info
    assert "MESH input" in back_info and "UVs" in back_info  # the MESH's mesh, not spot.obj
    src = gloading.load_mesh(str(inputs / "fuze.obj"))
    glb = gloading.load_mesh(str(plugin_host.output_dir / result.output("5", 0)))
    assert glb.num_faces == src.num_faces
    assert torch.allclose(glb.uvs, src.uvs, atol=1e-6)
    assert torch.allclose(glb.original_vertices(), src.original_vertices(), atol=1e-5)


def test_missing_mesh_file_still_refused_without_a_mesh(plugin_host, inputs):
    from comfyui_genesistex.headless import errors

    prompt = round_trip_prompt(plugin_host, "3d/not_there.obj")
    del prompt["4"]["inputs"]["mesh"]  # no MESH: the file is what the loader loads, so it must exist
    with pytest.raises(errors.PromptValidationError) as e:
        plugin_host.run_prompt(prompt)
    assert "not found" in str(e.value) and "not_there.obj" in str(e.value)


def test_core_3d_chain_voxel_to_savglb(plugin_host, inputs):
    if "VoxelToMesh" not in plugin_host.node_class_mappings or "SaveGLB" not in plugin_host.node_class_mappings:
        host_features.feature_missing(plugin_host.version, "core 3D nodes (VoxelToMesh, SaveGLB)")
    import trimesh

    g = PromptBuilder.for_nodes(plugin_host.node_class_mappings)
    voxel = g.add("1", "GTexTestSphereVoxel", resolution=20)
    core_in = g.add("2", "VoxelToMesh", voxel=voxel[0], algorithm="surface net", threshold=0.5)
    load = g.add("3", "GTexLoadMesh", mesh=core_in[0])
    uv = g.add("4", "GTexUVUnwrap", mesh=load[0], mode="xatlas", texture_size=256, padding=2)
    cams = g.add("5", "GTexCameraSet", preset="paper_sampling", width=64, height=64)
    image = g.add("6", "LoadImage", image="fuze_texture.jpg")
    views = g.add("7", "GTexRenderViews", mesh=uv[0], cameras=cams[0], texture=image[0])
    g.add("8", "PreviewImage", images=views[3])
    core_out = g.add("9", "GTexToCoreMesh", mesh=uv[0], texture=image[0])
    g.add("10", "SaveGLB", mesh=core_out[0], filename_prefix="mesh/gtex_core_chain")
    prompt = g.prompt()
    prompt["3"]["inputs"]["mesh_file"] = "3d/not_there.obj"  # unused: the MESH is connected
    result = plugin_host.run_prompt(prompt)

    saved = result.outputs["10"]["3d"]
    assert len(saved) == 1
    path = plugin_host.output_dir / saved[0]["subfolder"] / saved[0]["filename"]
    written = trimesh.load(str(path), force="mesh")
    ours = result.output("3", 0)
    unwrapped = result.output("4", 0)
    # SaveGLB wrote our unwrapped mesh (seams split vertices) in the voxel mesh's own units
    assert len(written.faces) == unwrapped.num_faces and len(written.vertices) == unwrapped.num_vertices
    assert np.allclose(written.vertices, unwrapped.original_vertices().numpy(), atol=1e-4)
    assert np.allclose(unwrapped.original_vertices().numpy().max(axis=0),
                       ours.original_vertices().numpy().max(axis=0), atol=1e-4)
    textured = result.output("7", 3)
    assert textured.shape == (4, 64, 64, 3) and float(textured.std()) > 0.01  # the texture shows on the ball
