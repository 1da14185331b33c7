"""Render glTF files in Blender (Cycles, CPU) under two lights, for scripts/pbr_figure.py. Run with the bpy
environment's Python; one JSON argument: {"files": [GLB, ...], "out": FOLDER, "samples": N, "size": PIXELS}.
Writes FOLDER/<file index>_<light index>.png."""

import json
import math
import sys
from pathlib import Path

import bpy
from mathutils import Vector

#: (name, direction towards a sun lamp in Blender's frame (+Z up, -Y the glTF front), strength): A from the upper
#: left front, where the stand-in views were painted from; B from the right, a little behind and low (a grazing
#: light that shows the normals and the metal).
#: Where the camera looks from (Blender's frame), towards the objects' centre.
VIEW = (-0.7, 1.0, 0.35)
LIGHTS = (("A", (-0.5, -0.6, 0.6), 4.0), ("B", (0.9, 0.35, 0.3), 4.0))


def _scene(samples: int, size: int):
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = True
    scene.render.resolution_x = scene.render.resolution_y = size
    scene.view_settings.view_transform = "Standard"
    world = bpy.data.worlds.new("grey")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.06, 0.06, 0.07, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 1.0
    scene.world = world
    return scene


def _frame(scene, objects):
    """A camera looking at the objects' bounds from the front-left, a little above."""
    corners = [obj.matrix_world @ Vector(c) for obj in objects for c in obj.bound_box]
    lo = Vector([min(c[i] for c in corners) for i in range(3)])
    hi = Vector([max(c[i] for c in corners) for i in range(3)])
    centre, radius = (lo + hi) / 2, (hi - lo).length / 2
    cam_data = bpy.data.cameras.new("cam")
    cam_data.lens = 50
    cam = bpy.data.objects.new("cam", cam_data)
    scene.collection.objects.link(cam)
    direction = Vector(VIEW).normalized()
    cam.location = centre + direction * radius * 2.5
    cam.rotation_euler = (centre - cam.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = cam


def main(spec):
    out = Path(spec["out"])
    out.mkdir(parents=True, exist_ok=True)
    for i, path in enumerate(spec["files"]):
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = _scene(int(spec["samples"]), int(spec["size"]))
        bpy.ops.import_scene.gltf(filepath=path)
        meshes = [o for o in scene.objects if o.type == "MESH"]
        _frame(scene, meshes)
        for k, (name, towards, strength) in enumerate(LIGHTS):
            lamp = bpy.data.lights.new(name, "SUN")
            lamp.energy = strength
            lamp.angle = math.radians(3)
            obj = bpy.data.objects.new(name, lamp)
            obj.rotation_euler = (-Vector(towards)).to_track_quat("-Z", "Y").to_euler()  # a sun shines along -Z
            scene.collection.objects.link(obj)
            scene.render.filepath = str(out / f"{i}_{k}.png")
            bpy.ops.render.render(write_still=True)
            bpy.data.objects.remove(obj)


main(json.loads(sys.argv[-1]))
