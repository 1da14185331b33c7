"""Import a glTF (or OBJ + MTL) file with Blender's own importer (bpy) and print, as the last line, one JSON object
of what it found: objects by type, armatures and their bones, actions, shape keys, the share of smooth-shaded faces, the
image that feeds each material's Principled BSDF Base Color, and what feeds its other inputs (an image's name, or
the node type, e.g. NORMAL_MAP). Run with the bpy environment's Python."""

import json
import sys

import bpy


def base_color_image(material):
    if material is None or not material.use_nodes:
        return None
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            links = node.inputs["Base Color"].links
            stack = [link.from_node for link in links]
            while stack:  # the importer may put a mix or a colour node between the image and the shader
                src = stack.pop()
                if src.type == "TEX_IMAGE" and src.image is not None:
                    return [src.image.name, list(src.image.size)]
                stack += [link.from_node for inp in src.inputs for link in inp.links]
    return None


def _upstream(socket):
    """The first image (its name) or, failing that, node type found upstream of ``socket``."""
    stack = [link.from_node for link in socket.links]
    types = []
    while stack:
        src = stack.pop()
        if src.type == "TEX_IMAGE" and src.image is not None:
            return src.image.name
        types.append(src.type)
        stack += [link.from_node for inp in src.inputs for link in inp.links]
    return types[0] if types else None


def shader_inputs(material):
    """Principled BSDF input -> what feeds it (for Roughness, Metallic, Normal, Emission Color, and the normal
    map node's own image under "Normal Map")."""
    if material is None or not material.use_nodes:
        return {}
    out = {}
    for node in material.node_tree.nodes:
        if node.type == "BSDF_PRINCIPLED":
            for name in ("Roughness", "Metallic", "Normal", "Emission Color", "Emission Strength"):
                if name in node.inputs and node.inputs[name].links:
                    out[name] = node.inputs[name].links[0].from_node.type if name == "Normal" else \
                        _upstream(node.inputs[name])
            if "Normal" in node.inputs and node.inputs["Normal"].links:
                out["Normal Map"] = _upstream(node.inputs["Normal"])
    return out


def main(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.lower().endswith(".obj"):
        bpy.ops.wm.obj_import(filepath=path)
    else:
        bpy.ops.import_scene.gltf(filepath=path)
    out = {"objects": {}, "armatures": {}, "actions": sorted(a.name for a in bpy.data.actions), "meshes": {}}
    for obj in bpy.data.objects:
        out["objects"][obj.name] = obj.type
        if obj.type == "ARMATURE":
            out["armatures"][obj.name] = sorted(b.name for b in obj.data.bones)
        if obj.type == "MESH":
            mesh = obj.data
            polys = len(mesh.polygons)
            smooth = sum(1 for p in mesh.polygons if p.use_smooth)
            keys = [k.name for k in mesh.shape_keys.key_blocks] if mesh.shape_keys else []
            out["meshes"][obj.name] = {
                "vertices": len(mesh.vertices), "faces": polys, "smooth_share": smooth / max(polys, 1),
                "shape_keys": keys, "vertex_groups": sorted(g.name for g in obj.vertex_groups),
                "armature_modifier": any(m.type == "ARMATURE" for m in obj.modifiers),
                "materials": {m.name: base_color_image(m) for m in mesh.materials if m is not None},
                "shader_inputs": {m.name: shader_inputs(m) for m in mesh.materials if m is not None},
            }
    print(json.dumps(out))


main(sys.argv[-1])
