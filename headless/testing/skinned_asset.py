"""A skinned, animated, textured glTF asset for tests and benchmarks: what a user's character file carries.

A capped cylinder (the "Body" mesh, its own xatlas UVs, normals, a base-colour image) bound to a two-joint rig
(``Bone_Root`` -> ``Bone_Tip`` under an ``Armature`` node), a morph target ("Bulge"), an animation ("Bend") that
turns the tip joint and drives the morph weight, a camera, a KHR_lights_punctual light, a material ``Skin`` with a
base colour factor and a metallic-roughness setting, and extras on the root, the mesh and the material. With
``visor=True`` it also has a part without UVs, as production assets do: a "Visor" (a sphere with normals, no UVs)
in a factor-only, see-through material "Glass". With ``head=True`` it has one texture per material, as a
character's body and head often do: a "Head" (a sphere with xatlas UVs of its own, under the tip joint) in a
material "Face" with its own 96x64 base-colour image. Written
with :func:`~comfyui_genesistex.gtex_core.gltf.glb_from`; the Khronos validator finds 0 errors and
0 warnings in it (tests/tools/validate_gltf.js).
"""

from __future__ import annotations

import io

import numpy as np

from ...gtex_core.gltf import glb_from

#: Names the file gives its parts (tests look for them after a round trip).
NODE_NAMES = ("Body", "Armature", "Bone_Root", "Bone_Tip", "Camera", "Lamp")
MATERIAL = "Skin"
ANIMATION = "Bend"
MORPH_TARGET = "Bulge"
#: The part without UVs of ``skinned_glb(visor=True)``: its node's name and its factor-only material's.
VISOR = "Visor"
GLASS = "Glass"
#: The second textured part of ``skinned_glb(head=True)``: its node's name, its material's, its image's size.
HEAD = "Head"
FACE = "Face"
FACE_IMAGE_SIZE = (96, 64)


def _body():
    """(vertices, faces, uvs, normals) of a capped cylinder along +Y from -1 to 1 with xatlas UVs."""
    import trimesh
    import xatlas

    shape = trimesh.creation.cylinder(radius=0.35, height=2.0, sections=16)
    shape.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
    shape = trimesh.Trimesh(*trimesh.remesh.subdivide(shape.vertices, shape.faces), process=True)
    vmapping, faces, uvs = xatlas.parametrize(np.asarray(shape.vertices, dtype=np.float32),
                                              np.asarray(shape.faces, dtype=np.uint32))
    vertices = np.asarray(shape.vertices, dtype=np.float32)[vmapping]
    normals = np.asarray(shape.vertex_normals, dtype=np.float32)[vmapping]
    return vertices, faces.astype(np.uint32), uvs.astype(np.float32), normals


def _albedo(size: int = 64, height: int | None = None) -> bytes:
    from PIL import Image

    yy, xx = np.mgrid[0:height or size, 0:size]
    checker = ((xx // 8 + yy // 8) % 2).astype(np.float32)
    if height is None:
        rgb = np.stack([0.3 + 0.6 * checker, 0.5 * np.ones_like(checker), 0.9 - 0.6 * checker], axis=-1)
    else:  # the face: warm stripes, unlike the body's checker
        rgb = np.stack([0.9 * np.ones_like(checker), 0.6 + 0.3 * checker, 0.4 * np.ones_like(checker)], axis=-1)
    buf = io.BytesIO()
    Image.fromarray((rgb * 255).astype(np.uint8), "RGB").save(buf, format="PNG")
    return buf.getvalue()


class _Buffer:
    """Accessors and bufferViews over one growing buffer."""

    def __init__(self):
        self.data = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def view(self, payload: bytes, target: int | None = None) -> int:
        self.data += b"\0" * (-len(self.data) % 4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(payload)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.data += payload
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        component = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125, np.dtype(np.uint16): 5123,
                     np.dtype(np.uint8): 5121}[array.dtype]
        acc = {"bufferView": self.view(np.ascontiguousarray(array).tobytes(), target), "componentType": component,
               "count": int(array.shape[0]), "type": kind}
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _visor():
    """(vertices, faces, normals) of a small sphere in front of the body's top: no UVs."""
    import trimesh

    shape = trimesh.creation.icosphere(subdivisions=2, radius=0.18)
    vertices = np.asarray(shape.vertices, dtype=np.float32)
    return vertices, np.asarray(shape.faces, dtype=np.uint32), np.asarray(shape.vertex_normals, dtype=np.float32)


def _head():
    """(vertices, faces, uvs, normals) of a small sphere with xatlas UVs of its own."""
    import trimesh
    import xatlas

    shape = trimesh.creation.icosphere(subdivisions=2, radius=0.25)
    vmapping, faces, uvs = xatlas.parametrize(np.asarray(shape.vertices, dtype=np.float32),
                                              np.asarray(shape.faces, dtype=np.uint32))
    vertices = np.asarray(shape.vertices, dtype=np.float32)[vmapping]
    normals = np.asarray(shape.vertex_normals, dtype=np.float32)[vmapping]
    return vertices, faces.astype(np.uint32), uvs.astype(np.float32), normals


def skinned_glb(visor: bool = False, head: bool = False) -> bytes:
    """The asset as GLB bytes (the same bytes on every call); ``visor``: with the part without UVs; ``head``:
    with a second part whose material has a texture of its own."""
    vertices, faces, uvs, normals = _body()
    height = (vertices[:, 1] + 1.0) / 2.0
    tip = np.clip((height - 0.3) / 0.4, 0.0, 1.0).astype(np.float32)
    joints = np.zeros((len(vertices), 4), dtype=np.uint8)
    joints[:, 1] = tip > 0  # the validator warns of a joint named with zero weight
    weights = np.zeros((len(vertices), 4), dtype=np.float32)
    weights[:, 0], weights[:, 1] = 1.0 - tip, tip
    bulge = np.zeros_like(vertices)
    middle = np.exp(-(vertices[:, 1] / 0.4) ** 2)
    bulge[:, 0], bulge[:, 2] = vertices[:, 0] * middle * 0.5, vertices[:, 2] * middle * 0.5

    buf = _Buffer()
    array, element = 34962, 34963
    attributes = {
        "POSITION": buf.accessor(vertices, "VEC3", array, bounds=True),
        "NORMAL": buf.accessor(normals, "VEC3", array),
        "TEXCOORD_0": buf.accessor(np.c_[uvs[:, 0], 1.0 - uvs[:, 1]].astype(np.float32), "VEC2", array),
        "JOINTS_0": buf.accessor(joints, "VEC4", array),
        "WEIGHTS_0": buf.accessor(weights, "VEC4", array),
    }
    indices = buf.accessor(faces.reshape(-1), "SCALAR", element)
    target = buf.accessor(bulge.astype(np.float32), "VEC3", array, bounds=True)
    inverse_bind = np.stack([np.eye(4, dtype=np.float32), np.eye(4, dtype=np.float32)])
    inverse_bind[0][1, 3] = 1.0  # Bone_Root sits at y = -1: its inverse moves +1 (glTF matrices are column-major)
    ibm = buf.accessor(np.ascontiguousarray(inverse_bind.transpose(0, 2, 1)).reshape(2, 16), "MAT4")
    times = np.array([0.0, 0.5, 1.0], dtype=np.float32)
    half = np.sin(np.array([0.0, 0.4, 0.0]) / 2.0)
    rotations = np.c_[np.zeros(3), np.zeros(3), half, np.cos(np.array([0.0, 0.4, 0.0]) / 2.0)].astype(np.float32)
    t_in = buf.accessor(times, "SCALAR", bounds=True)
    rot_out = buf.accessor(rotations, "VEC4")
    morph_out = buf.accessor(np.array([0.0, 1.0, 0.0], dtype=np.float32), "SCALAR")
    image_view = buf.view(_albedo())
    if visor:
        v_points, v_faces, v_normals = _visor()
        visor_prim = {"attributes": {"POSITION": buf.accessor(v_points, "VEC3", array, bounds=True),
                                     "NORMAL": buf.accessor(v_normals, "VEC3", array)},
                      "indices": buf.accessor(v_faces.reshape(-1), "SCALAR", element), "material": 1}

    doc = {
        "asset": {"version": "2.0", "generator": "GenesisTex test asset", "extras": {"author": "tests"}},
        "extensionsUsed": ["KHR_lights_punctual"],
        "extensions": {"KHR_lights_punctual": {"lights": [{"name": "Lamp", "type": "point", "intensity": 5.0}]}},
        "scene": 0,
        "scenes": [{"name": "Scene", "nodes": [0, 1, 4, 5]}],
        "nodes": [
            {"name": "Body", "mesh": 0, "skin": 0},
            {"name": "Armature", "children": [2]},
            {"name": "Bone_Root", "translation": [0.0, -1.0, 0.0], "children": [3]},
            {"name": "Bone_Tip", "translation": [0.0, 1.0, 0.0]},
            {"name": "Camera", "camera": 0, "translation": [0.0, 0.0, 4.0]},
            {"name": "Lamp", "translation": [2.0, 2.0, 2.0], "extensions": {"KHR_lights_punctual": {"light": 0}}},
        ],
        "cameras": [{"name": "View", "type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}],
        "skins": [{"name": "Rig", "joints": [2, 3], "inverseBindMatrices": ibm, "skeleton": 2}],
        "meshes": [{"name": "BodyMesh", "weights": [0.0], "extras": {"targetNames": [MORPH_TARGET]},
                    "primitives": [{"attributes": attributes, "indices": indices, "material": 0,
                                    "targets": [{"POSITION": target}]}]}],
        "materials": [{"name": MATERIAL, "extras": {"shader": "skin"},
                       "pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                "baseColorFactor": [0.8, 0.6, 0.5, 1.0],
                                                "metallicFactor": 0.1, "roughnessFactor": 0.7}}],
        "textures": [{"sampler": 0, "source": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"name": "skin_albedo", "bufferView": image_view, "mimeType": "image/png"}],
        "animations": [{"name": ANIMATION,
                        "channels": [{"sampler": 0, "target": {"node": 3, "path": "rotation"}},
                                     {"sampler": 1, "target": {"node": 0, "path": "weights"}}],
                        "samplers": [{"input": t_in, "output": rot_out, "interpolation": "LINEAR"},
                                     {"input": t_in, "output": morph_out, "interpolation": "LINEAR"}]}],
        "accessors": buf.accessors,
        "bufferViews": buf.views,
        "buffers": [{"byteLength": len(buf.data) + (-len(buf.data) % 4)}],
        "extras": {"project": "round trip"},
    }
    if visor:
        doc["nodes"].append({"name": VISOR, "mesh": 1, "translation": [0.0, 0.75, 0.3]})
        doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)
        doc["meshes"].append({"name": "VisorMesh", "primitives": [visor_prim]})
        doc["materials"].append({"name": GLASS, "alphaMode": "BLEND",
                                 "pbrMetallicRoughness": {"baseColorFactor": [0.2, 0.4, 0.9, 0.5],
                                                          "metallicFactor": 0.0, "roughnessFactor": 0.1}})
    if head:
        h_points, h_faces, h_uvs, h_normals = _head()
        head_prim = {"attributes": {"POSITION": buf.accessor(h_points, "VEC3", array, bounds=True),
                                    "NORMAL": buf.accessor(h_normals, "VEC3", array),
                                    "TEXCOORD_0": buf.accessor(np.c_[h_uvs[:, 0], 1.0 - h_uvs[:, 1]]
                                                               .astype(np.float32), "VEC2", array)},
                     "indices": buf.accessor(h_faces.reshape(-1), "SCALAR", element),
                     "material": len(doc["materials"])}
        face_view = buf.view(_albedo(*FACE_IMAGE_SIZE))
        doc["nodes"].append({"name": HEAD, "mesh": len(doc["meshes"]), "translation": [0.0, 1.2, 0.0]})
        doc["nodes"][3]["children"] = [len(doc["nodes"]) - 1]  # carried by the tip joint
        doc["meshes"].append({"name": "HeadMesh", "primitives": [head_prim]})
        doc["images"].append({"name": "face_albedo", "bufferView": face_view, "mimeType": "image/png"})
        doc["textures"].append({"sampler": 0, "source": len(doc["images"]) - 1})
        doc["materials"].append({"name": FACE, "pbrMetallicRoughness": {
            "baseColorTexture": {"index": len(doc["textures"]) - 1}, "metallicFactor": 0.0, "roughnessFactor": 0.6}})
        doc["accessors"], doc["bufferViews"] = buf.accessors, buf.views
        doc["buffers"] = [{"byteLength": len(buf.data) + (-len(buf.data) % 4)}]
    return glb_from(doc, bytes(buf.data) + b"\0" * (-len(buf.data) % 4))
