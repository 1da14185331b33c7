"""Scene files for tests and benchmarks: a CesiumMilkTruck-like GLB (a scaled, turned root, an empty node, four
geometries, the wheels instanced on two nodes), optionally textured as the Cesium truck is (every geometry's UVs in
its own quarter of one shared image), and a multi-object OBJ (objects, a group, one texture), built with trimesh and
xatlas."""

from __future__ import annotations

import json
import struct

import numpy as np
import trimesh

T = trimesh.transformations


def glb_json(data: bytes) -> dict:
    """The JSON chunk of GLB bytes (nodes, meshes, images)."""
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20:20 + length])


#: The quarter of the shared image each truck geometry's UVs lie in (u0, v0); each is half the image wide.
QUARTERS = {"BodyMesh": (0.0, 0.0), "CabMesh": (0.5, 0.0), "TankMesh": (0.0, 0.5), "Wheels": (0.5, 0.5)}
#: The colour of each quarter in :func:`quarter_image` (the red and green channels also ramp with u and v inside).
QUARTER_BLUE = {"BodyMesh": 0.1, "CabMesh": 0.4, "TankMesh": 0.7, "Wheels": 1.0}


def quarter_image(size: int = 128) -> np.ndarray:
    """(size, size, 3) uint8: blue says the quarter, red and green ramp with u and v (row 0 is v = 1)."""
    u = (np.arange(size) + 0.5) / size
    v = 1.0 - (np.arange(size) + 0.5) / size
    img = np.zeros((size, size, 3))
    img[..., 0] = (u[None, :] * 2.0) % 1.0
    img[..., 1] = (v[:, None] * 2.0) % 1.0
    for name, (u0, v0) in QUARTERS.items():
        rows = (v >= v0) & (v < v0 + 0.5)
        cols = (u >= u0) & (u < u0 + 0.5)
        img[np.ix_(rows, cols, [2])] = QUARTER_BLUE[name]
    return (img * 255 + 0.5).astype(np.uint8)


def _in_quarter(shape, name: str, material):
    import xatlas

    vmapping, faces, uvs = xatlas.parametrize(np.asarray(shape.vertices, dtype=np.float32),
                                              np.asarray(shape.faces, dtype=np.uint32))
    u0, v0 = QUARTERS[name]
    uv = np.asarray(uvs, dtype=np.float64) * 0.45 + [u0 + 0.025, v0 + 0.025]  # inside its quarter, a margin
    visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return trimesh.Trimesh(np.asarray(shape.vertices)[vmapping], faces.astype(np.int64), visual=visual,
                           process=False)


def truck_glb(path, textured: bool = False):
    from PIL import Image

    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(quarter_image(), "RGB"))

    def geometry(shape, name):
        return _in_quarter(shape, name, material) if textured else shape

    scene = trimesh.Scene()
    scene.graph.update(frame_from=scene.graph.base_frame, frame_to="Truck",
                       matrix=T.scale_matrix(100.0) @ T.rotation_matrix(0.3, [0, 1, 0]))  # centimetres, turned
    scene.add_geometry(geometry(trimesh.creation.box((4.0, 1.0, 2.0)), "BodyMesh"), node_name="Body",
                       geom_name="BodyMesh", parent_node_name="Truck",
                       transform=T.translation_matrix([0, 1.0, 0]))
    scene.add_geometry(geometry(trimesh.creation.box((1.2, 1.0, 1.8)), "CabMesh"), node_name="Cab",
                       geom_name="CabMesh", parent_node_name="Truck",
                       transform=T.translation_matrix([2.4, 1.3, 0]))
    scene.add_geometry(geometry(trimesh.creation.cylinder(0.8, 3.0), "TankMesh"), node_name="Tank",
                       geom_name="TankMesh", parent_node_name="Truck",
                       transform=T.translation_matrix([-0.5, 2.2, 0])
                       @ T.rotation_matrix(np.pi / 2, [0, 1, 0]))
    scene.graph.update(frame_from="Truck", frame_to="Axles", matrix=T.translation_matrix([0, 0.4, 0]))
    wheels = geometry(trimesh.creation.cylinder(0.4, 2.2, sections=24), "Wheels")
    for name, x in (("WheelsFront", 1.5), ("WheelsBack", -1.5)):
        scene.add_geometry(wheels, node_name=name, geom_name="Wheels", parent_node_name="Axles",
                           transform=T.translation_matrix([x, 0, 0]))

    def instance(tree):  # both wheel nodes place one glTF mesh, as in the Cesium truck
        nodes = {n["name"]: n for n in tree["nodes"]}
        nodes["WheelsBack"]["mesh"] = nodes["WheelsFront"]["mesh"]

    path.write_bytes(trimesh.exchange.gltf.export_glb(scene, tree_postprocessor=instance))
    return scene


def objects_obj(folder) -> str:
    """A multi-object OBJ in ``folder``: objects "Crate" and "Barrel" (the barrel's lid a group "Lid" of it),
    one material with one texture (``crates.png``, :func:`quarter_image`), every object's UVs in its own quarter.
    Returns the OBJ's file name."""
    from PIL import Image

    Image.fromarray(quarter_image(), "RGB").save(folder / "crates.png")
    (folder / "crates.mtl").write_text("newmtl wood\nKd 1 1 1\nmap_Kd crates.png\n")
    crate = _in_quarter(trimesh.creation.box((1.0, 1.0, 1.0)), "BodyMesh", None)
    barrel = _in_quarter(trimesh.creation.cylinder(0.4, 1.2, sections=16), "TankMesh", None)
    barrel.apply_translation([2.0, 0.0, 0.0])
    lid = barrel.vertices[:, 2] > 0.55  # the cylinder runs along z
    lines = ["mtllib crates.mtl", "usemtl wood"]
    offset = 0
    for shape in (crate, barrel):
        lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in shape.vertices]
        lines += [f"vt {a:.9g} {b:.9g}" for a, b in shape.visual.uv]
    def face(f, o):
        return "f " + " ".join(f"{k + o + 1}/{k + o + 1}" for k in f)
    lines.append("o Crate")
    lines += [face(f, 0) for f in crate.faces]
    offset = len(crate.vertices)
    top = lid[barrel.faces].all(axis=1)
    lines.append("o Barrel")
    lines += [face(f, offset) for f in barrel.faces[~top]]
    lines.append("g Lid")
    lines += [face(f, offset) for f in barrel.faces[top]]
    (folder / "crates.obj").write_text("\n".join(lines) + "\n")
    return "crates.obj"
