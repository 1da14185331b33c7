"""Scene structure through load and export: a CesiumMilkTruck-like GLB (a scaled root, an empty node, four
geometries, the wheels instanced on two nodes) comes back as the same node tree with its names and transforms, its
vertices where they were in the file's units, sharing one texture atlas."""

from __future__ import annotations

import numpy as np
import pytest
import scene_files
import torch
import trimesh

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import mesh as gmesh
from comfyui_genesistex.gtex_core import uv as guv


def _world_tree(scene) -> dict:
    """node -> (parent, world matrix, world-space bounds of its geometry or None)."""
    g = scene.graph
    out = {}
    for node in g.nodes:
        if node == g.base_frame:
            continue
        world, geom = g.get(node)
        bounds = None
        if geom:
            placed = scene.geometry[geom].copy()
            placed.apply_transform(world)
            bounds = placed.bounds
        out[node] = (g.transforms.parents.get(node), world, bounds)
    return out


@pytest.fixture
def truck(tmp_path):
    path = tmp_path / "truck.glb"
    scene_files.truck_glb(path)
    return path


def test_the_input_is_instanced(truck):
    tree = scene_files.glb_json(truck.read_bytes())
    nodes = {n["name"]: n for n in tree["nodes"]}
    assert nodes["WheelsBack"]["mesh"] == nodes["WheelsFront"]["mesh"]
    assert len({n.get("mesh") for n in tree["nodes"] if "mesh" in n}) == 4


def test_the_scene_tree_survives_load_unwrap_and_export(truck):
    mesh = gmesh.load_mesh(str(truck))
    assert mesh.scene is not None and mesh.scene.num_parts == 5
    assert {n.name for n in mesh.scene.nodes} == {"Truck", "Body", "Cab", "Tank", "Axles", "WheelsFront",
                                                  "WheelsBack"}
    assert any("instances made unique" in note for note in mesh.notes)
    unwrapped = guv.xatlas_unwrap(mesh)
    assert unwrapped.scene is mesh.scene  # face order is kept by the unwrap
    data = gexport.glb_bytes(unwrapped, torch.rand(64, 64, 3))

    before = _world_tree(trimesh.load(str(truck), force="scene"))
    after = _world_tree(trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="scene"))
    assert sorted(after) == sorted(before)
    for node, (parent, world, bounds) in before.items():
        parent2, world2, bounds2 = after[node]
        assert parent2 == parent, node
        assert np.allclose(world2, world, atol=1e-6), node  # the same transforms, units kept (x 100)
        if bounds is None:
            assert bounds2 is None, node
        else:
            assert np.allclose(bounds2, bounds, atol=1e-3), node  # the geometry where it was, in centimetres
    tree = scene_files.glb_json(data)
    assert len(tree["images"]) == 1 and len(tree["materials"]) == 1  # one shared atlas
    names = {n["name"]: n for n in tree["nodes"]}
    assert names["WheelsBack"]["mesh"] != names["WheelsFront"]["mesh"]  # made unique: each has its own texels


def test_faces_keep_their_part_when_degenerate_ones_are_dropped():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0], [2, 1, 0]], dtype=float)
    f = np.array([[0, 1, 2], [3, 3, 4], [3, 4, 5]])
    nodes = (gmesh.SceneNode("a", "", (1.0,) * 16, (1.0,) * 16, 0, "A"),
             gmesh.SceneNode("b", "", (1.0,) * 16, (1.0,) * 16, 1, "B"))
    m = gmesh.mesh_from_arrays(v, f, scene=(nodes, np.array([0, 1, 1])))
    assert m.num_faces == 2 and m.scene is not None
    assert m.scene.face_part.tolist() == [0, 1]


def test_a_single_object_file_has_no_scene_layout(mesh_path):
    assert gmesh.load_mesh(str(mesh_path("spot.obj"))).scene is None
