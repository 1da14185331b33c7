"""A GLB rebuilt from the mesh: its objects, names, transforms, UVs, normals, the painted texture and maps.

The route of every format but glTF, of textures ``per_object``, and the fallback where the user's document cannot
take the texture (:mod:`.route` decides, and says what a rebuild drops). trimesh writes the file: each scene part's
faces as the geometry of its node, in the node's own frame, so world positions and units are the source's.
"""

from __future__ import annotations

import typing

import numpy as np
import torch

from .. import gltf as gltf_document
from ..geometry import GTexMesh
from ..uv import object_textures as gobject_textures


def _pil(texture):
    from PIL import Image

    if isinstance(texture, np.ndarray):
        return Image.fromarray(np.ascontiguousarray(texture[..., :3]), "RGB")
    arr = (texture.detach().cpu().float().clamp(0, 1).numpy()[..., :3] * 255.0 + 0.5).astype(np.uint8)
    return Image.fromarray(arr, "RGB")


def _material(texture: torch.Tensor, name: str | None = None, maps: dict | None = None):
    """A trimesh PBR material with the painted base colour and the given maps (glTF's packing: :mod:`..gltf.maps`;
    factors neutral where a map is given)."""
    import trimesh

    given = gltf_document.maps.packed(maps or {})
    orm = given.get("orm")
    mr = orm if orm is not None else given.get("metallic_roughness")
    ao = orm if orm is not None else given.get("occlusion")
    extra = {}
    if given.get("emissive") is not None:
        extra = {"emissiveTexture": _pil(given["emissive"]), "emissiveFactor": [1.0, 1.0, 1.0]}
    return trimesh.visual.material.PBRMaterial(
        name=name, baseColorTexture=_pil(texture), doubleSided=True,
        metallicFactor=1.0 if mr is not None else 0.0, roughnessFactor=1.0,
        metallicRoughnessTexture=_pil(mr) if mr is not None else None,
        occlusionTexture=_pil(ao) if ao is not None else None,
        normalTexture=_pil(given["normal"]) if given.get("normal") is not None else None, **extra)


def rebuilt(mesh: GTexMesh, uvs: torch.Tensor, texture: torch.Tensor, metadata: dict[str, str] | None,
             per_object: bool, maps: dict | None = None) -> bytes:
    """A GLB built from the mesh: its objects, names and transforms, UVs, the texture, normals."""
    import trimesh

    # trimesh stores UVs v-up (like us) and flips to glTF's v-down when writing.
    if mesh.scene is not None and mesh.scene.num_parts > 1:
        scene = _scene_of_parts(mesh, _object_geometry(mesh, uvs, texture, per_object, maps))
    else:
        only = mesh.materials.names[0] if mesh.materials is not None and len(mesh.materials.names) == 1 else None
        visual = trimesh.visual.TextureVisuals(uv=uvs.numpy().astype(np.float64),
                                               material=_material(texture, only, maps))
        # normalisation is a move and a uniform scale: the render-space normals are the user's directions
        scene = trimesh.Scene(trimesh.Trimesh(mesh.original_vertices().numpy(), mesh.faces.numpy(), visual=visual,
                                              vertex_normals=mesh.export_normals.numpy().astype(np.float64),
                                              process=False))

    def add_extras(tree: dict) -> None:
        if metadata:
            tree.setdefault("asset", {})["extras"] = {str(k): str(v) for k, v in metadata.items()}

    # NORMAL always: without it glTF clients must shade flat (Blender imports every face flat, three.js too)
    glb = typing.cast(bytes, trimesh.exchange.gltf.export_glb(scene, include_normals=True,
                                                              tree_postprocessor=add_extras))
    if not (maps or {}).get("normal") is not None:
        return glb
    # trimesh writes no tangents: the normal map's frame added (gltf.tangents), as the write-back does
    doc, binary = gltf_document.parse_glb(glb)
    with_map = {k for k, m in enumerate(doc.get("materials") or []) if "normalTexture" in m}
    binary, _ = gltf_document.tangents.add_tangents(doc, binary or b"", with_map)
    doc["buffers"] = [{"byteLength": len(binary)}]
    return gltf_document.glb_from(doc, binary)


def _object_geometry(mesh: GTexMesh, uvs: torch.Tensor, texture: torch.Tensor, per_object: bool,
                     maps: dict | None = None):
    """part -> (world vertices (N, 3), faces (M, 3), uvs (N, 2), material, world normals (N, 3)) for every part
    that owns texels."""
    assert mesh.scene is not None
    if per_object:
        names = {n.part: n.geometry or n.name for n in mesh.scene.nodes if n.part >= 0}
        return {part: (o.vertices, o.faces, o.uvs, _material(o.texture, names[part]), o.normals)
                for part, o in gobject_textures.split_textures(mesh, texture).items()}
    material = _material(texture, None, maps)
    world = mesh.original_vertices().numpy()
    faces_all = mesh.faces.numpy()
    uv_all = uvs.numpy().astype(np.float64)
    normals_all = mesh.export_normals.numpy()
    out = {}
    for part in sorted(set(mesh.instance_of.values())):
        faces = faces_all[mesh.part_faces[part].numpy()]
        if len(faces):  # every face of a part can have been dropped as degenerate: its node stays, empty
            used, remapped = np.unique(faces, return_inverse=True)
            out[part] = (world[used], remapped.reshape(-1, 3), uv_all[used], material, normals_all[used])
    return out


def _scene_of_parts(mesh: GTexMesh, geometry: dict):
    """The source's scene rebuilt: every node with its name, parent and transform; each part's faces as the
    geometry of its node, in the node's own frame (so world positions and units are the source's). An instance
    that shares an earlier instance's texels places that instance's geometry again (instancing kept); one that
    got texels of its own (after an unwrap) becomes a geometry of its own (made unique)."""
    import trimesh

    layout = mesh.scene
    assert layout is not None
    scene = trimesh.Scene()
    used_names: set[str] = set()
    placed: dict[int, str] = {}
    for node in layout.nodes:
        local = np.asarray(node.local, dtype=np.float64).reshape(4, 4)
        parent = node.parent or scene.graph.base_frame
        owner = mesh.instance_of.get(node.part, node.part)
        if node.part >= 0 and owner in placed:  # an instance sharing an earlier instance's texels: its mesh again
            scene.graph.update(frame_from=parent, frame_to=node.name, matrix=local, geometry=placed[owner])
            continue
        if node.part not in geometry:  # an empty node, or a part whose faces were all dropped as degenerate
            scene.graph.update(frame_from=parent, frame_to=node.name, matrix=local)
            continue
        points_world, faces, uv, material, normals_world = geometry[node.part]
        world = np.asarray(node.world, dtype=np.float64).reshape(4, 4)
        points = np.c_[points_world, np.ones(len(points_world))] @ np.linalg.inv(world).T
        visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
        shape = trimesh.Trimesh(points[:, :3], faces, visual=visual, process=False,
                                vertex_normals=_node_frame_normals(normals_world, world))
        name = node.geometry or node.name
        k = 1
        while name in used_names:  # an instance made unique: its own copy of the geometry
            name, k = f"{node.geometry or node.name}.{k}", k + 1
        used_names.add(name)
        placed[node.part] = name
        scene.add_geometry(shape, node_name=node.name, geom_name=name, parent_node_name=parent, transform=local)
    return scene


def _node_frame_normals(normals_world: np.ndarray, world: np.ndarray) -> np.ndarray:
    """World normals in a node's own frame (its points are ``inv(world) @ p``): the inverse transpose of
    ``inv(world)``'s linear part is ``world``'s transpose; unit length again (a scaled node)."""
    local = np.asarray(normals_world, dtype=np.float64) @ world[:3, :3]
    length = np.linalg.norm(local, axis=1, keepdims=True)
    return np.where(length > 1e-12, local / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))
