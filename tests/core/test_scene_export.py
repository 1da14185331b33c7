"""Scene structure through load and export: a CesiumMilkTruck-like GLB (a scaled root, an empty node, four
geometries, the wheels instanced on two nodes) comes back as the same node tree with its names and transforms, its
vertices where they were in the file's units, sharing one texture atlas."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.diffusion import sampling as gsampling
from comfyui_genesistex.gtex_core.refine import edit as gedit
from comfyui_genesistex.gtex_core.render import cameras as gcam
from comfyui_genesistex.gtex_core.uv import object_textures as gobject_textures
from comfyui_genesistex.headless.testing import scene_files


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
    mesh = gloading.load_mesh(str(truck))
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
    assert gloading.load_mesh(str(mesh_path("spot.obj"))).scene is None


# ----------------------------------------------------------------------------------------------------------------
# A textured scene: every geometry's UVs in one shared image (as the Cesium truck is)


@pytest.fixture
def textured_truck(tmp_path):
    path = tmp_path / "textured_truck.glb"
    scene_files.truck_glb(path, textured=True)
    return path


def _parts(mesh) -> dict[str, int]:
    return {n.name: n.part for n in mesh.scene.nodes if n.part >= 0}


def _wheels(mesh) -> tuple[int, int]:
    """(the wheel part that owns the wheels' texels, the one that shares them): the first in the node tree owns."""
    parts = _parts(mesh)
    first = next(n.name for n in mesh.scene.nodes if n.name.startswith("Wheels"))
    other = "WheelsBack" if first == "WheelsFront" else "WheelsFront"
    return parts[first], parts[other]


def test_a_textured_scene_keeps_its_uvs_and_texture(textured_truck):
    mesh = gloading.load_mesh(str(textured_truck))
    assert mesh.uvs is not None and mesh.texture is not None and tuple(mesh.texture.shape) == (128, 128, 3)
    assert np.array_equal((mesh.texture.numpy() * 255 + 0.5).astype(np.uint8), scene_files.quarter_image())
    assert any("instances sharing their texels" in note for note in mesh.notes)
    check = guv.check_existing_uvs(mesh)
    assert check.valid, check.reason
    parts = _parts(mesh)
    primary, shared = _wheels(mesh)
    assert mesh.instance_of[shared] == primary  # the file's instancing, the same UVs: one set of texels
    assert all(mesh.instance_of[parts[n]] == parts[n] for n in ("Body", "Cab", "Tank"))
    assert mesh.instance_of[primary] == primary
    shared_faces = int((mesh.scene.face_part == shared).sum())
    assert mesh.texel_faces.numel() == mesh.num_faces - shared_faces


def test_texels_shared_by_instances_have_one_surface_point(textured_truck):
    mesh = gloading.load_mesh(str(textured_truck))
    primary, shared = _wheels(mesh)
    face_id = grender.rasterize_uv(mesh, 128).face_id
    owners = mesh.scene.face_part[face_id[face_id >= 0]]
    assert not bool((owners == shared).any())  # one instance owns the wheels' texels
    assert bool((owners == primary).any())
    # the other still shows that texture: both instances sample the same UVs
    wheels_uv = mesh.uvs[mesh.faces[mesh.scene.face_part == primary]]
    assert torch.equal(wheels_uv, mesh.uvs[mesh.faces[mesh.scene.face_part == shared]])


def test_instances_sharing_texels_stay_instanced(textured_truck):
    mesh = gloading.load_mesh(str(textured_truck))
    data = gexport.glb_bytes(mesh, mesh.texture)
    tree = scene_files.glb_json(data)
    nodes = {n["name"]: n for n in tree["nodes"]}
    assert nodes["WheelsBack"]["mesh"] == nodes["WheelsFront"]["mesh"]
    # written back into the file: its own meshes (instancing included; smooth normals added, the file had none),
    # the one image replaced
    source = scene_files.glb_json(textured_truck.read_bytes())["meshes"]
    assert [m.get("name") for m in tree["meshes"]] == [m.get("name") for m in source] and len(tree["images"]) == 1
    for mine, theirs in zip(tree["meshes"], source):
        for p, q in zip(mine["primitives"], theirs["primitives"]):
            assert {k: v for k, v in p["attributes"].items() if k != "NORMAL"} == q["attributes"]
    before = _world_tree(trimesh.load(str(textured_truck), force="scene"))
    after = _world_tree(trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="scene"))
    for node, (parent, world, bounds) in before.items():
        assert after[node][0] == parent and np.allclose(after[node][1], world, atol=1e-6), node
        if bounds is not None:
            assert np.allclose(after[node][2], bounds, atol=1e-3), node


def test_an_unwrap_gives_instances_texels_of_their_own(textured_truck):
    unwrapped = guv.xatlas_unwrap(gloading.load_mesh(str(textured_truck)))
    assert all(p == q for p, q in unwrapped.instance_of.items())
    tree = scene_files.glb_json(gexport.glb_bytes(unwrapped, torch.rand(64, 64, 3)))
    nodes = {n["name"]: n for n in tree["nodes"]}
    assert nodes["WheelsBack"]["mesh"] != nodes["WheelsFront"]["mesh"] and len(tree["meshes"]) == 5


class TestOneTexturePerObject:
    def test_each_object_gets_its_own_material_and_texture(self, textured_truck):
        mesh = gloading.load_mesh(str(textured_truck))
        data = gexport.glb_bytes(mesh, mesh.texture, per_object=True)
        tree = scene_files.glb_json(data)
        assert len(tree["images"]) == 4 and len(tree["materials"]) == 4  # the wheels' instances share one
        assert {m["name"] for m in tree["materials"]} == set(scene_files.QUARTERS)
        nodes = {n["name"]: n for n in tree["nodes"]}
        assert nodes["WheelsBack"]["mesh"] == nodes["WheelsFront"]["mesh"]
        out = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="scene")
        assert np.allclose(out.bounds, trimesh.load(str(textured_truck), force="scene").bounds, atol=1e-3)

    def test_the_object_textures_show_what_the_atlas_showed(self, textured_truck):
        mesh = gloading.load_mesh(str(textured_truck))
        atlas = mesh.texture
        objects = gobject_textures.split_textures(mesh, atlas)
        parts = {n.geometry: n.part for n in mesh.scene.nodes if n.part >= 0 and mesh.instance_of[n.part] == n.part}
        assert sorted(objects) == sorted(parts.values())
        for geometry, part in parts.items():
            obj = objects[part]
            faces = mesh.faces[mesh.scene.face_part == part]
            # the colour at every face's centre, from the object's texture and from the atlas
            own_uv = torch.from_numpy(obj.uvs[obj.faces]).float().mean(dim=1)
            atlas_uv = mesh.uvs[faces].mean(dim=1)
            own = grender.sample_texture(obj.texture, own_uv)
            painted = grender.sample_texture(atlas, atlas_uv)
            assert float((own - painted).abs().max()) < 0.06, geometry
            assert float((own[:, 2] - scene_files.QUARTER_BLUE[geometry]).abs().max()) < 0.02, geometry
            side = obj.texture.shape[0]
            assert side % 64 == 0 and 64 <= side <= 128

    def test_the_side_keeps_the_density(self):
        assert gobject_textures.object_side(1000, 4000, 1024) == 512  # a quarter of the texels: half the side
        assert gobject_textures.object_side(3000, 4000, 1000) == 896  # 866 rounded up to a multiple of 64
        assert gobject_textures.object_side(10, 4000, 1024) == 64
        assert gobject_textures.object_side(4000, 4000, 1024) == 1024

    def test_a_single_object_has_no_objects_to_split(self, mesh_path):
        mesh = gloading.load_mesh(str(mesh_path("fuze.obj")))
        with pytest.raises(guv.UVError, match="one object"):
            gobject_textures.split_textures(mesh, mesh.texture)
        data = gexport.glb_bytes(mesh, mesh.texture, per_object=True)  # the export keeps the one atlas
        assert len(scene_files.glb_json(data)["images"]) == 1


def test_a_stroke_on_either_instance_marks_their_shared_texels(textured_truck):
    """A mask drawn over one wheel instance on a view lifts onto the wheels' texels whichever instance owns them."""
    mesh = gloading.load_mesh(str(textured_truck))
    primary, shared = _wheels(mesh)
    cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 128, 128, name="sampling")
    wheel_texels = grender.texel_geometry(mesh, 128).mask & torch.isin(
        mesh.scene.face_part[grender.rasterize_uv(mesh, 128).face_id.clamp_min(0)], torch.tensor([primary]))
    for instance in (primary, shared):
        best = None
        for cam in cams:  # the view that sees most of this instance
            view = grender.view_geometry(mesh, cam, 128, 128)
            on = view.mask & (mesh.scene.face_part[view.frags.face_id.clamp_min(0)] == instance)
            if best is None or int(on.sum()) > int(best[1].sum()):
                best = (cam, on)
        cam, stroke = best
        lifted = gedit.lift_view_mask(mesh, cam, stroke.float(), 128)
        assert float(lifted[wheel_texels].sum()) > 0.1 * float(stroke.sum()), instance
        assert float(lifted[~wheel_texels].max()) < 1.0  # other objects only where a filtered edge touches


def test_views_paint_shared_texels_on_every_instance(tmp_path):
    """Two instances of a textured box, the second turned half a turn: one front view sees the box's front on the
    first and its back on the second, so both sides' texels are painted (each is seen on some instance)."""
    box = scene_files._in_quarter(trimesh.creation.box((1.0, 1.0, 1.0)), "BodyMesh", trimesh.visual.material.
                                  PBRMaterial(baseColorTexture=Image.fromarray(scene_files.quarter_image())))
    scene = trimesh.Scene()
    T = trimesh.transformations
    scene.add_geometry(box, node_name="A", geom_name="Box", transform=T.translation_matrix([-1.0, 0, 0]))
    scene.add_geometry(box, node_name="B", geom_name="Box",
                       transform=T.translation_matrix([1.0, 0, 0]) @ T.rotation_matrix(np.pi, [0, 1, 0]))
    path = tmp_path / "two_boxes.glb"

    def instance(tree):  # B places A's glTF mesh
        nodes = {n["name"]: n for n in tree["nodes"]}
        nodes["B"]["mesh"] = nodes["A"]["mesh"]

    path.write_bytes(trimesh.exchange.gltf.export_glb(scene, tree_postprocessor=instance))
    mesh = gloading.load_mesh(str(path))
    owner = mesh.instance_of[1]
    assert owner == mesh.instance_of[0] and mesh.texel_faces.numel() == 12
    cams = gcam.make_camera_set([(0, 0)], 128, 128, name="front")
    _, coverage = grender.bake_views(mesh, cams, torch.ones(1, 128, 128, 3), 128)
    face_id = grender.rasterize_uv(mesh, 128).face_id
    v = mesh.vertices[mesh.faces]
    normal_z = torch.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0], dim=1)[:, 2]  # on the owning instance
    inside = face_id >= 0
    facing = torch.zeros_like(inside)
    facing[inside] = normal_z[face_id[inside]] > 0
    away = inside & ~facing & (normal_z[face_id.clamp_min(0)] < 0)
    assert float(coverage[facing].float().mean()) > 0.8  # chart borders at the silhouette are left out
    assert float(coverage[away].float().mean()) > 0.8  # seen on the turned instance (0 on the owner alone)
    # the sampler's latent views see them too (Algorithm 1 ties the views through these texels)
    latent = gsampling.build_latent_views(mesh, cams, 128)
    assert float(latent.covered[0, 0][away].float().mean()) > 0.5


def _two_boxes(tmp_path, second):
    """Two nodes placing one textured box (glTF instancing); ``second`` is the second node's transform."""
    box = scene_files._in_quarter(trimesh.creation.box((1.0, 1.0, 1.0)), "BodyMesh", trimesh.visual.material.
                                  PBRMaterial(baseColorTexture=Image.fromarray(scene_files.quarter_image())))
    scene = trimesh.Scene()
    scene.add_geometry(box, node_name="A", geom_name="Box",
                       transform=trimesh.transformations.translation_matrix([-1.0, 0, 0]))
    scene.add_geometry(box, node_name="B", geom_name="Box", transform=second)

    def instance(tree):
        nodes = {n["name"]: n for n in tree["nodes"]}
        nodes["B"]["mesh"] = nodes["A"]["mesh"]

    path = tmp_path / "two_boxes.glb"
    path.write_bytes(trimesh.exchange.gltf.export_glb(scene, tree_postprocessor=instance))
    return gloading.load_mesh(str(path))


def test_a_mirrored_instance_shares_texels_too(tmp_path):
    mirror = trimesh.transformations.translation_matrix([1.0, 0, 0]) @ np.diag([-1.0, 1.0, 1.0, 1.0])
    mesh = _two_boxes(tmp_path, mirror)
    parts = _parts(mesh)
    assert mesh.instance_of[parts["B"]] == mesh.instance_of[parts["A"]]
    assert guv.check_existing_uvs(mesh).valid
    tree = scene_files.glb_json(gexport.glb_bytes(mesh, mesh.texture))
    nodes = {n["name"]: n for n in tree["nodes"]}
    assert nodes["A"]["mesh"] == nodes["B"]["mesh"]


def test_one_texture_per_object_from_a_non_square_atlas(textured_truck):
    mesh = gloading.load_mesh(str(textured_truck))
    atlas = torch.nn.functional.interpolate(mesh.texture.permute(2, 0, 1)[None], size=(64, 128),
                                            mode="bilinear")[0].permute(1, 2, 0)
    objects = gobject_textures.split_textures(mesh, atlas)
    assert len(objects) == 4 and all(o.texture.shape[0] == o.texture.shape[1] for o in objects.values())


def test_further_instances_keep_only_their_texels(textured_truck):
    """The sharing instance's texel points are kept compactly: exactly the texels the owning wheels cover."""
    mesh = gloading.load_mesh(str(textured_truck))
    primary, shared = _wheels(mesh)
    (layer,) = grender.instance_texel_points(mesh, 128)
    face_id = grender.rasterize_uv(mesh, 128).face_id.reshape(-1)
    owned = ((face_id >= 0) & (mesh.scene.face_part[face_id.clamp_min(0)] == primary)).nonzero().squeeze(1)
    assert torch.equal(layer.index, owned)
    assert layer.position.shape == (owned.numel(), 3)
    assert not torch.allclose(layer.position, grender.texel_geometry(mesh, 128).position.reshape(-1, 3)[owned])
