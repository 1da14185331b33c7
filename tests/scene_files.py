"""Scene files for tests: a CesiumMilkTruck-like GLB (a scaled, turned root, an empty node, four geometries, the
wheels instanced on two nodes), built with trimesh."""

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


def truck_glb(path):
    scene = trimesh.Scene()
    scene.graph.update(frame_from=scene.graph.base_frame, frame_to="Truck",
                       matrix=T.scale_matrix(100.0) @ T.rotation_matrix(0.3, [0, 1, 0]))  # centimetres, turned
    scene.add_geometry(trimesh.creation.box((4.0, 1.0, 2.0)), node_name="Body", geom_name="BodyMesh",
                       parent_node_name="Truck", transform=T.translation_matrix([0, 1.0, 0]))
    scene.add_geometry(trimesh.creation.box((1.2, 1.0, 1.8)), node_name="Cab", geom_name="CabMesh",
                       parent_node_name="Truck", transform=T.translation_matrix([2.4, 1.3, 0]))
    scene.add_geometry(trimesh.creation.cylinder(0.8, 3.0), node_name="Tank", geom_name="TankMesh",
                       parent_node_name="Truck", transform=T.translation_matrix([-0.5, 2.2, 0])
                       @ T.rotation_matrix(np.pi / 2, [0, 1, 0]))
    scene.graph.update(frame_from="Truck", frame_to="Axles", matrix=T.translation_matrix([0, 0.4, 0]))
    wheels = trimesh.creation.cylinder(0.4, 2.2, sections=24)
    for name, x in (("WheelsFront", 1.5), ("WheelsBack", -1.5)):
        scene.add_geometry(wheels, node_name=name, geom_name="Wheels", parent_node_name="Axles",
                           transform=T.translation_matrix([x, 0, 0]))

    def instance(tree):  # both wheel nodes place one glTF mesh, as in the Cesium truck
        nodes = {n["name"]: n for n in tree["nodes"]}
        nodes["WheelsBack"]["mesh"] = nodes["WheelsFront"]["mesh"]

    path.write_bytes(trimesh.exchange.gltf.export_glb(scene, tree_postprocessor=instance))
    return scene
