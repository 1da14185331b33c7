"""The geometry graph (GTexLoadMesh -> GTexUVUnwrap -> GTexCameraSet -> GTexRenderViews -> GTexExportGLB) in a real
ComfyUI engine, and its bad-input errors as a user sees them."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.headless.workflows import PromptBuilder

from . import harness

NODE_IDS = ("GTexLoadMesh", "GTexUVUnwrap", "GTexCameraSet", "GTexRenderViews", "GTexExportGLB")


def geometry_prompt(host, mesh_file="3d/fuze.obj", mode="keep_if_valid", width=64, height=64,
                    prefix="GenesisTex/fuze", fill_gutters=False, texture_image="fuze_texture.jpg", preset=None):
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    mesh = g.add("1", "GTexLoadMesh")
    uv = g.add("2", "GTexUVUnwrap", mesh=mesh, mode=mode, texture_size=512, padding=2)
    cams = g.add("3", "GTexCameraSet", preset=preset or "paper_sampling", azimuths="0, 90",
                 width=width, height=height)
    image = g.add("4", "LoadImage", image=texture_image)
    views = g.add("5", "GTexRenderViews", mesh=uv, cameras=cams, texture=image)
    g.add("6", "PreviewImage", images=views[3])
    g.add("7", "GTexExportGLB", mesh=uv, texture=image, filename_prefix=prefix, fill_gutters=fill_gutters)
    prompt = g.prompt()
    # set after building: the tests give names outside the node's list on purpose (the host and node refuse them)
    prompt["1"]["inputs"]["mesh_file"] = mesh_file
    return prompt


def test_nodes_registered_with_categories(plugin_host):
    mappings = plugin_host.node_class_mappings
    for node_id in NODE_IDS:
        assert node_id in mappings
        cls = mappings[node_id]
        assert cls.CATEGORY.startswith("GenesisTex/")
        # every input a user sees has a tooltip (hidden inputs such as PROMPT are the host's)
        types = cls.INPUT_TYPES()
        for section in (types.get("required", {}), types.get("optional", {})):
            for name, spec in section.items():
                assert len(spec) > 1 and spec[1].get("tooltip"), f"{node_id}.{name} has no tooltip"


def test_geometry_graph_runs_and_glb_round_trips(plugin_host, inputs):
    result = plugin_host.run_prompt(geometry_prompt(plugin_host))
    depth, normal, mask, textured = (result.output("5", k) for k in range(4))
    assert depth.shape == (4, 64, 64, 3) and normal.shape == (4, 64, 64, 3)
    assert mask.shape == (4, 64, 64) and textured.shape == (4, 64, 64, 3)
    for t in (depth, normal, mask, textured):
        assert t.dtype == torch.float32 and float(t.min()) >= 0 and float(t.max()) <= 1
    fg = mask > 0.5
    assert float(depth[..., 0][~fg].abs().max()) == 0.0  # background 0 in the hint
    assert float(depth[..., 0][fg].max()) == pytest.approx(1.0)
    assert 0.05 < float(mask.mean()) < 0.9
    assert torch.allclose(textured[~fg], torch.ones(int((~fg).sum()), 3))  # background level 1.0
    # the paper's sampling views see different sides: masks differ between front and side
    assert not torch.equal(mask[0], mask[1])
    assert "kept" in result.output("2", 1)

    rel = result.output("7", 0)
    assert rel == "GenesisTex/fuze_00001_.glb"
    assert result.outputs["7"]["3d"] == [{"filename": "fuze_00001_.glb", "subfolder": "GenesisTex", "type": "output"}]
    path = plugin_host.output_dir / rel
    back = gloading.load_mesh(str(path))
    src = gloading.load_mesh(str(inputs / "fuze.obj"))
    assert torch.allclose(back.uvs, src.uvs, atol=1e-6)
    tex = np.asarray(Image.open(inputs / "fuze uv.jpg").convert("RGB"))
    assert np.array_equal((back.texture.numpy() * 255 + 0.5).astype(np.uint8), tex)
    assert torch.allclose(back.original_vertices(), src.original_vertices(), atol=1e-5)

    # Running again never overwrites: a new counter.
    again = plugin_host.run_prompt(geometry_prompt(plugin_host))
    assert again.output("7", 0) == "GenesisTex/fuze_00002_.glb"


def test_xatlas_path_and_gutters(plugin_host, inputs):
    """Duck's own UVs overlap (mirrored halves): the graph unwraps and the export fills the gutters."""
    prompt = geometry_prompt(plugin_host, "3d/Duck.glb", prefix="GenesisTex/duck", fill_gutters=True)
    result = plugin_host.run_prompt(prompt)
    assert "overlap" in result.output("2", 1)
    back = gloading.load_mesh(str(plugin_host.output_dir / result.output("7", 0)))
    assert back.num_faces == gloading.load_mesh(str(inputs / "Duck.glb")).num_faces
    assert float(back.uvs.min()) >= 0 and float(back.uvs.max()) <= 1
    # Gutter fill: no black texels left between charts (the input texture has none either)
    assert float(back.texture.sum(-1).min()) > 0.0


class TestBadInputInTheEngine:
    def test_prefix_escaping_output_folder(self, plugin_host, inputs):
        outside = plugin_host.output_dir.parent / "escape_00001_.glb"
        with pytest.raises(harness.PromptValidationError) as e:  # at validation, before anything runs
            plugin_host.run_prompt(geometry_prompt(plugin_host, prefix="../escape"))
        msg = str(e.value)
        assert "filename_prefix" in msg and "'..'" in msg
        assert not outside.exists()

    def test_mesh_outside_input_folder_refused(self, plugin_host, inputs, tmp_path):
        secret = plugin_host.input_dir.parent / "secret.obj"
        shutil.copy(inputs / "fuze.obj", secret)
        with pytest.raises(harness.PromptValidationError) as e:
            plugin_host.run_prompt(geometry_prompt(plugin_host, mesh_file="../secret.obj"))
        assert "outside ComfyUI's input folder" in str(e.value)

    def test_missing_mesh(self, plugin_host, inputs):
        with pytest.raises(harness.PromptValidationError) as e:
            plugin_host.run_prompt(geometry_prompt(plugin_host, mesh_file="3d/missing.obj"))
        assert "not found" in str(e.value)

    def test_size_not_multiple_of_8(self, plugin_host, inputs):
        result = plugin_host.run_prompt(geometry_prompt(plugin_host, width=100), check=False)
        assert not result.success
        assert "width must be a multiple of 8" in result.error_summary()

    def test_mismatched_custom_lists(self, plugin_host, inputs):
        p = geometry_prompt(plugin_host, preset="custom")
        p["3"]["inputs"]["elevations"] = "0, 10, 20"
        result = plugin_host.run_prompt(p, check=False)
        assert "3 elevations and 2 azimuths" in result.error_summary()

    def test_texture_batch_refused(self, plugin_host, inputs):
        plugin_host.put_value("two_textures", torch.rand(2, 32, 32, 3))
        p = geometry_prompt(plugin_host)
        p["4"] = {"class_type": "GTexTestValue", "inputs": {"key": "two_textures"}}
        result = plugin_host.run_prompt(p, check=False)
        assert "batch of 2" in result.error_summary()


def test_a_scene_exports_as_the_same_objects(plugin_host, inputs):
    """A multi-object GLB through Load Mesh -> UV Unwrap -> Export GLB: the node tree, names and world positions
    come back (units kept), one texture atlas; Load Mesh says the instances were made unique."""
    import trimesh

    from comfyui_genesistex.headless.testing import scene_files

    scene_files.truck_glb(inputs / "truck.glb")
    g = PromptBuilder.for_nodes(plugin_host.node_class_mappings)
    mesh = g.add("load", "GTexLoadMesh", mesh_file="3d/truck.glb")
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, texture_size=256, padding=2)
    image = g.add("img", "LoadImage", image="fuze_texture.jpg")
    g.add("export", "GTexExportGLB", mesh=uv, texture=image, filename_prefix="GenesisTex/truck")
    r = plugin_host.run_prompt(g.prompt())
    assert "instances made unique" in r.output("load", 1)
    data = (plugin_host.output_dir / r.output("export", 0)).read_bytes()
    tree = scene_files.glb_json(data)
    assert {n["name"] for n in tree["nodes"]} == {"Truck", "Body", "Cab", "Tank", "Axles", "WheelsFront",
                                                  "WheelsBack"}
    assert len(tree["images"]) == 1
    src = trimesh.load(str(inputs / "truck.glb"), force="scene")
    out = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="scene")
    assert np.allclose(out.bounds, src.bounds, atol=1e-3)  # in the file's units (x 100), where it was
    for node in ("Body", "WheelsBack"):
        assert np.allclose(out.graph.get(node)[0], src.graph.get(node)[0], atol=1e-6)


def test_a_textured_scene_keeps_its_texture_and_instances(plugin_host, inputs):
    """A multi-object GLB whose objects share one texture (as the Cesium truck): Load Mesh -> UV Unwrap (keep) ->
    Mesh Texture -> Export GLB with one texture per object. The file's UVs and texture are kept (the scene's
    texture can start an edit), the wheels stay one instanced mesh, and each object gets a texture of its own."""
    from comfyui_genesistex.headless.testing import scene_files

    scene_files.truck_glb(inputs / "textured_truck.glb", textured=True)
    g = PromptBuilder.for_nodes(plugin_host.node_class_mappings)
    mesh = g.add("load", "GTexLoadMesh", mesh_file="3d/textured_truck.glb")
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, mode="keep_if_valid", texture_size=256, padding=2)
    own = g.add("own", "GTexMeshTexture", mesh=uv, texture_size=0)
    g.add("export", "GTexExportGLB", mesh=uv, texture=own, filename_prefix="GenesisTex/truck",
          textures="per_object")
    r = plugin_host.run_prompt(g.prompt())
    assert "instances sharing their texels" in r.output("load", 1)
    assert r.output("uv", 1).startswith("kept the mesh's own UVs")
    assert tuple(r.output("own", 0).shape) == (1, 128, 128, 3)
    tree = scene_files.glb_json((plugin_host.output_dir / r.output("export", 0)).read_bytes())
    nodes = {n["name"]: n for n in tree["nodes"]}
    assert nodes["WheelsBack"]["mesh"] == nodes["WheelsFront"]["mesh"]
    assert len(tree["images"]) == 4 and {m["name"] for m in tree["materials"]} == set(scene_files.QUARTERS)


def test_obj_objects_come_back_as_objects(plugin_host, inputs):
    """An OBJ with objects and a group: the GLB has one node per object/group (the group beneath its object),
    the OBJ beside it one ``o`` per object."""
    from comfyui_genesistex.headless.testing import scene_files

    scene_files.objects_obj(inputs)
    g = PromptBuilder.for_nodes(plugin_host.node_class_mappings)
    mesh = g.add("load", "GTexLoadMesh", mesh_file="3d/crates.obj")
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, mode="xatlas", texture_size=256, padding=2)
    image = g.add("img", "LoadImage", image="fuze_texture.jpg")
    g.add("export", "GTexExportGLB", mesh=uv, texture=image, filename_prefix="GenesisTex/crates", also_obj=True)
    r = plugin_host.run_prompt(g.prompt())
    glb = plugin_host.output_dir / r.output("export", 0)
    tree = scene_files.glb_json(glb.read_bytes())
    names = [n["name"] for n in tree["nodes"]]
    assert sorted(names) == ["Barrel", "Crate", "Lid"]
    barrel = next(n for n in tree["nodes"] if n["name"] == "Barrel")
    assert [tree["nodes"][k]["name"] for k in barrel["children"]] == ["Lid"]
    obj_text = glb.with_suffix(".obj").read_text()
    assert [line for line in obj_text.splitlines() if line.startswith("o ")] == ["o Crate", "o Barrel", "o Lid"]
