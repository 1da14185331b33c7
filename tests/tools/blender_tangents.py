"""Compare a GLB's own TANGENT frame with the MikkTSpace frame Blender computes for it (the frame Blender reads a
normal map in: its glTF importer does not read TANGENT). Takes a GLB of one mesh with one primitive; prints, as the
last line, one JSON object: loops compared, the mean / 99th-percentile angle between the tangents in degrees, and
the share of loops whose handedness agrees. Run with the bpy environment's Python."""

import json
import struct
import sys

import bpy
import numpy as np

COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def _accessor(doc, binary, index):
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    n = COMPONENTS[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    assert acc["componentType"] == 5126 and view.get("byteStride", 4 * n) == 4 * n, "float, tightly packed"
    return np.frombuffer(binary, np.float32, acc["count"] * n, start).reshape(-1, n)


def main(path):
    data = open(path, "rb").read()
    length = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + length])
    binary = data[20 + length + 8:]
    [mesh] = doc["meshes"]
    [prim] = mesh["primitives"]
    ours = _accessor(doc, binary, prim["attributes"]["TANGENT"])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    [obj] = [o for o in bpy.data.objects if o.type == "MESH"]
    me = obj.data
    assert len(me.vertices) == len(ours), "Blender kept the file's vertices"
    me.calc_tangents(uvmap=me.uv_layers[0].name)
    # glTF (x, y, z) is Blender's (x, -z, y)
    theirs = np.array([loop.tangent[:] for loop in me.loops])
    signs = np.array([loop.bitangent_sign for loop in me.loops])
    vertex = np.array([loop.vertex_index for loop in me.loops])
    mine = ours[vertex]
    mine_b = np.stack([mine[:, 0], -mine[:, 2], mine[:, 1]], 1)
    cos = (theirs * mine_b).sum(1) / (np.linalg.norm(theirs, axis=1) * np.linalg.norm(mine_b, axis=1) + 1e-12)
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    print(json.dumps({"loops": int(len(angle)), "mean_deg": float(angle.mean()),
                      "p99_deg": float(np.percentile(angle, 99)), "handedness": float((signs == mine[:, 3]).mean())}))


main(sys.argv[-1])
