"""Scene flattening: a loaded file's scene (a glTF node tree, an OBJ's objects and groups) as parts in world space.

Each node that places a geometry gives one part, its vertices transformed by the node's world transform (an
instanced geometry gives one part per instance), and every node of the tree is kept as a
:class:`~.mesh.SceneNode` (parents first) so the export can rebuild the same objects, names and transforms. An
OBJ has no transforms: its objects and groups (told apart by :mod:`.obj_objects`) become identity nodes.
"""

from __future__ import annotations

import collections
import dataclasses
import typing
from dataclasses import dataclass

import numpy as np

from .. import geometry as gmesh
from ..geometry import MeshError, SceneNode
from ..gltf.reindex import ORIGIN_ATTRIBUTE

#: Most nodes a scene (a glTF's node tree) may have: far beyond real assets; a file of more is refused with a message
#: before its tree is walked. An OBJ's objects are capped in obj_objects (MAX_GEOMETRIES and the caps beside it).
MAX_SCENE_NODES = 100_000


def _matrix(m) -> tuple[float, ...]:
    return tuple(float(x) for x in np.asarray(m, dtype=np.float64).reshape(16))


def obj_scene_parts(scene, parts, stem: str) -> tuple[list, list[int], list[SceneNode]]:
    """An OBJ's objects and groups as scene nodes: one node per object at the root (named by ``o``), one per group
    beneath its object (or at the root before any ``o``), in the order the file uses them; a node places the faces
    of exactly its (object, group). OBJ has no transforms: every node is the identity.

    Args:
        scene: the trimesh Scene the OBJ was split into (one geometry per (material, object, group) state).
        parts: (geometry name, :class:`~.obj_objects.ObjPart`) per geometry, from
            :func:`~.obj_objects.match_geometries`.
        stem: the file's stem, the name of faces before any ``o`` or ``g``.

    Returns:
        The geometries, the part index of each, and the nodes.
    """
    identity = _matrix(np.eye(4))
    keys = list(dict.fromkeys(part for _, part in parts))  # in the order the file first uses them
    names: set[str] = set()

    def unique(base: str) -> str:
        out, k = base, 1
        while out in names:
            out, k = f"{base}.{k}", k + 1
        names.add(out)
        return out

    nodes: list[SceneNode] = []
    object_node: dict = {}
    part_node: dict = {}
    for key in keys:
        if key.obj is not None and key.obj not in object_node:
            object_node[key.obj] = len(nodes)
            nodes.append(SceneNode(unique(key.obj), "", identity, identity))
        if key.obj is not None and key.group is None:  # the object's own faces
            part_node[key] = object_node[key.obj]
        else:  # a group beneath its object, or at the root (faces before any name: the file's stem)
            parent = "" if key.obj is None else nodes[object_node[key.obj]].name
            part_node[key] = len(nodes)
            nodes.append(SceneNode(unique(key.group or stem), parent, identity, identity))
    for k, key in enumerate(keys):
        node = nodes[part_node[key]]
        nodes[part_node[key]] = dataclasses.replace(node, part=k, geometry=node.name)
    index = {key: k for k, key in enumerate(keys)}
    return [scene.geometry[name] for name, _ in parts], [index[part] for _, part in parts], nodes


@dataclass(frozen=True, eq=False)
class Placed:
    """A geometry placed in world space by one node: what the flattening reads of it (a fraction of the cost of
    copying the trimesh object per instance). The visual is the geometry's own, shared and only read.

    Attributes:
        vertices: (V, 3) float64 positions in the file's world frame.
        faces: (F, 3) int64 indices, winding reversed where the node mirrors.
        visual: the geometry's trimesh visual (UVs, material).
        normals: (V, 3) the file's normals in the world frame (unit length), or None when it gave none.
        origins: (V, 2) int64 where each vertex came from in the glTF document
            (:func:`.gltf_reindex.tag_origins`), or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    visual: typing.Any
    normals: np.ndarray | None = None
    origins: np.ndarray | None = None


def file_normals(geom) -> np.ndarray | None:
    """(V, 3) the normals a geometry's file gave (a :class:`Placed` part's, or a trimesh mesh's that trimesh
    read from the file: present in its cache before anything asked trimesh to compute them), else None."""
    if isinstance(geom, Placed):
        return geom.normals
    cached = geom._cache.cache.get("vertex_normals")  # trimesh computes them on access: only a read value counts
    if cached is None or np.shape(cached) != np.shape(geom.vertices):
        return None
    return np.asarray(cached, dtype=np.float64)


def vertex_origins(geom) -> np.ndarray | None:
    """(V, 2) the origins a geometry was tagged with at load (a :class:`Placed` part's or a trimesh mesh's vertex
    attribute, carried through trimesh's processing), else None."""
    if isinstance(geom, Placed):
        return geom.origins
    tag = geom.vertex_attributes.get(ORIGIN_ATTRIBUTE) if hasattr(geom, "vertex_attributes") else None
    if tag is None or np.shape(tag) != (len(geom.vertices), 2):
        return None
    return np.asarray(tag, dtype=np.int64)


def _transform_normals(normals: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Normals under the transform ``world``: the inverse transpose of its linear part, made unit again."""
    linear = world[:3, :3]
    try:
        out = normals @ np.linalg.inv(linear)  # (inv(L)^T n)^T = n^T inv(L)
    except np.linalg.LinAlgError:  # a flattening scale: no direction survives it, the export computes them
        return np.full_like(normals, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        return out / np.linalg.norm(out, axis=1, keepdims=True)


def _place(geom, world: np.ndarray) -> Placed:
    """``geom`` transformed by ``world`` as trimesh's ``apply_transform`` does it: a transform that mirrors
    reverses the faces' winding, so they keep facing out."""
    from trimesh.transformations import flips_winding, transform_points

    faces = np.asarray(geom.faces)
    if np.abs(world[:3, :3] - np.eye(3)).max() >= 1e-6 and flips_winding(world):
        faces = np.ascontiguousarray(np.fliplr(faces))
    normals = file_normals(geom)
    if normals is not None:
        normals = _transform_normals(normals, world)
    return Placed(transform_points(geom.vertices, world), faces, geom.visual, normals, vertex_origins(geom))


def scene_parts(scene, source: str = "scene") -> tuple[list[Placed], list[SceneNode]]:
    """The scene's triangle meshes in world space (one per node that places a geometry, instances included) and
    every node of its tree, parents first (what the export rebuilds).

    One pass from the root: each node's world transform is its parent's times its own edge, read once from the
    graph (trimesh's ``graph.get`` walks the whole path per node through ``multi_dot``, whose chain ordering is
    cubic in the path: a 100-node chain took 8 s). Refuses, before copying any geometry, a scene whose placed
    instances add up to more than :data:`~..geometry.build.MAX_FACES` faces (a small file can place one mesh a
    million times).

    Raises:
        MeshError: more than MAX_SCENE_NODES nodes, or more than MAX_FACES placed faces.
    """
    import trimesh
    from trimesh.transformations import fix_rigid

    max_faces = gmesh.build.MAX_FACES  # the one face cap of every mesh, read when called (tests lower it)
    graph = scene.graph
    children = graph.transforms.children
    parents = graph.transforms.parents
    edges = graph.transforms.edge_data
    node_data = graph.transforms.node_data
    repair = graph.repair_rigid
    base = graph.base_frame
    identity = np.eye(4)

    def finish(matrix: np.ndarray) -> np.ndarray:  # what graph.get returns: rigid transforms repaired
        return fix_rigid(matrix, max_deviance=repair) if repair is not None else matrix

    n_nodes = len(node_data) - (base in node_data)
    if n_nodes > MAX_SCENE_NODES:
        raise MeshError(f"{source}: the scene has {n_nodes} nodes, more than the supported {MAX_SCENE_NODES}; "
                        "merge or delete objects (e.g. join meshes in Blender) and export it again.")
    raw_world: dict = {base: identity}
    order: list = []
    queue = collections.deque(children.get(base, []))
    while queue:  # breadth first: parents before children
        node = queue.popleft()
        if node in raw_world:  # a node reached twice (not a tree): the first path wins, as in trimesh's forest
            continue
        parent = parents.get(node, base)
        local = np.asarray(edges.get((parent, node), {}).get("matrix", identity), dtype=np.float64)
        raw_world[node] = raw_world.get(parent, identity) @ local
        order.append((node, parent, local))
        queue.extend(children.get(node, []))
    meshes: list[Placed] = []
    nodes: list[SceneNode] = []
    placed_faces = 0
    for node, parent, local in order:
        geom_name = node_data.get(node, {}).get("geometry")
        geom = scene.geometry.get(geom_name) if geom_name else None
        world = finish(raw_world[node])
        part = -1
        if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
            placed_faces += len(geom.faces)
            if placed_faces > max_faces:
                raise MeshError(
                    f"{source}: its nodes place more than the supported {max_faces} faces in all (instances "
                    f"counted, {len(meshes) + 1} placed so far); decimate the meshes or use fewer instances.")
            part = len(meshes)
            meshes.append(_place(geom, world))
        nodes.append(SceneNode(str(node), "" if parent == base else str(parent), _matrix(finish(local)),
                               _matrix(world), part, str(geom_name or "") if part >= 0 else ""))
    return meshes, nodes
