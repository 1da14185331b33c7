"""Loading stays near-linear in the file's size: an OBJ of thousands of small objects (matched to trimesh's split
geometries by one lookup each, not by comparing every pair) and a glTF whose nodes form a deep chain (world
transforms from one pass down the tree, not a walk of the chain per node); what cannot be read in near-linear
time is refused, or read unsplit, with a message naming the file and the numbers.

Time bounds are ratios to a small file of the same kind (best of a few runs), so they hold on a slow machine."""

from __future__ import annotations

import base64
import functools
import json
import math
import time

import numpy as np
import pytest
import trimesh

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core.loading import obj_objects
from comfyui_genesistex.gtex_core.loading import scene as scene_flatten


def many_objects_obj(n: int, twins: int = 0) -> str:
    """An OBJ of ``n`` tetrahedra, each its own ``o part<k>`` with its own four vertices at distinct positions;
    the first ``twins`` objects come in pairs at one position (twin 2j and 2j + 1 are exact duplicates)."""
    lines = []
    for k in range(n):
        x, y = (k // 2 * 3.0, -10.0) if k < twins else (k % 100 * 3.0, k // 100 * 3.0)
        b = 4 * k
        lines += [f"v {x} {y} 0", f"v {x + 1} {y} 0", f"v {x} {y + 1} 0", f"v {x} {y} 1", f"o part{k}",
                  f"f {b + 1} {b + 2} {b + 3}", f"f {b + 1} {b + 2} {b + 4}", f"f {b + 1} {b + 3} {b + 4}",
                  f"f {b + 2} {b + 3} {b + 4}"]
    return "\n".join(lines) + "\n"


def _local(d: int) -> np.ndarray:
    """Node d's transform in the chain: a translation and a small turn about z (so the order matters)."""
    angle = 0.01 * (d % 7)
    m = trimesh.transformations.rotation_matrix(angle, [0, 0, 1])
    m[:3, 3] = [1.0, 0.5 * (d % 2), 0.25]
    return m


def chain_gltf(depth: int, every: int = 1) -> str:
    """A glTF (JSON, buffer embedded) whose ``depth`` nodes form one chain, each the child of the previous with
    the transform :func:`_local`; the deepest node places the one triangle mesh, and so does every node
    d % every == 0 when ``every`` > 0."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    blob = pos.tobytes() + np.array([0, 1, 2], np.uint16).tobytes() + b"\0\0"
    nodes = []
    for d in range(depth):
        m = _local(d)
        half = 0.01 * (d % 7) / 2
        node = {"name": f"n{d}", "translation": m[:3, 3].tolist(),
                "rotation": [0.0, 0.0, math.sin(half), math.cos(half)]}  # x, y, z, w
        if d + 1 < depth:
            node["children"] = [d + 1]
        if (every > 0 and d % every == 0) or d == depth - 1:
            node["mesh"] = 0
        nodes.append(node)
    doc = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes,
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                        {"buffer": 0, "byteOffset": 36, "byteLength": 6}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0],
                       "max": [1, 1, 0]},
                      {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
    }
    return json.dumps(doc)


def _best_time(path, runs: int) -> tuple[float, gmesh.GTexMesh]:
    best, mesh = math.inf, None
    for _ in range(runs):
        t = time.perf_counter()
        mesh = gloading.load_mesh(str(path))
        best = min(best, time.perf_counter() - t)
    assert mesh is not None
    return best, mesh


def _ratio_bound(small, large, size_ratio: float, factor: float = 3.0) -> tuple[float, gmesh.GTexMesh]:
    """Load a tiny file first (trimesh imports its loaders lazily), then time small and large: asserts
    t_large / t_small < factor * size_ratio; returns the ratio and the large file's mesh."""
    t_small, _ = _best_time(small, 3)
    t_large, mesh = _best_time(large, 2)
    ratio = t_large / max(t_small, 1e-3)
    assert ratio < factor * size_ratio, (f"{large.name}: {t_large:.2f} s, {ratio:.0f}x the {t_small:.3f} s of "
                                         f"{small.name} for {size_ratio:.0f}x the size: not near-linear")
    return ratio, mesh


class TestManyObjects:
    def test_obj_of_many_objects_loads_in_near_linear_time(self, tmp_path):
        # before: 800 objects made 320 000 array_equal calls (about 10 s here, ~110x the 40-object file)
        (tmp_path / "warm.obj").write_text(many_objects_obj(3))
        gloading.load_mesh(str(tmp_path / "warm.obj"))
        small, large = tmp_path / "small.obj", tmp_path / "large.obj"
        small.write_text(many_objects_obj(40))
        large.write_text(many_objects_obj(800))
        _, mesh = _ratio_bound(small, large, 20)
        assert mesh.scene is not None and [n.name for n in mesh.scene.nodes] == [f"part{k}" for k in range(800)]
        counts = np.bincount(mesh.scene.face_part.numpy(), minlength=800)
        assert counts.tolist() == [4] * 800
        # each object's own faces: part k's positions are its own tetrahedron's
        verts = mesh.original_vertices().numpy()
        first = mesh.faces[mesh.scene.face_part == 799].numpy()
        assert np.allclose(verts[first].min(axis=(0, 1)), [99 * 3.0, 7 * 3.0, 0.0], atol=1e-5)

    def test_twins_still_keep_the_file_as_one_object(self, tmp_path):
        # two objects with the same positions and triangle count cannot be told apart (as before the lookup)
        (tmp_path / "twins.obj").write_text(many_objects_obj(300, twins=2))
        mesh = gloading.load_mesh(str(tmp_path / "twins.obj"))
        assert mesh.scene is None and mesh.num_faces == 1200
        assert any("could not be told apart" in note for note in mesh.notes)

    def test_matching_compares_like_array_equal_with_nan(self):
        text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 0\no A\nf 1 2 3\no B\nf 2 3 4\n"
        a = trimesh.Trimesh([[-0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False)  # -0.0 is 0.0
        b = trimesh.Trimesh([[1, 0, 0], [0, 1, 0], [math.nan, 0, 0]], [[0, 1, 2]], process=False)
        assert obj_objects.match_geometries({"gb": b, "ga": a}, text) == [
            ("ga", obj_objects.ObjPart("A", None)), ("gb", obj_objects.ObjPart("B", None))]
        c = trimesh.Trimesh([[1, 0, 0], [0, 1, 0], [2, 0, 0]], [[0, 1, 2]], process=False)
        assert obj_objects.match_geometries({"ga": a, "gc": c}, text) is None  # B matches nothing
        assert obj_objects.match_geometries({"ga": a, "gb": b, "x": c}, text) is None  # a geometry left over
        twin = trimesh.Trimesh(np.asarray(a.vertices), [[0, 2, 1]], process=False)
        assert obj_objects.match_geometries({"ga": a, "gt": twin, "gb": b}, text) is None  # A matches two

    def test_a_split_past_the_caps_reads_the_file_as_one_object(self, tmp_path, monkeypatch):
        monkeypatch.setattr(obj_objects, "MAX_GEOMETRIES", 30)
        (tmp_path / "many.obj").write_text(many_objects_obj(40))
        mesh = gloading.load_mesh(str(tmp_path / "many.obj"))
        assert mesh.scene is None and mesh.num_faces == 160
        assert any("not kept apart (40 object/group/material parts, more than the 30 supported)" in note
                   for note in mesh.notes)
        monkeypatch.setattr(obj_objects, "MAX_GEOMETRIES", 10_000)
        monkeypatch.setattr(obj_objects, "MAX_SPLIT_GEOMETRY_VERTICES", 40 * 160 - 1)
        mesh = gloading.load_mesh(str(tmp_path / "many.obj"))
        assert mesh.scene is None and any("40 object/group/material parts over 160 vertices" in n for n in mesh.notes)

    def test_too_many_materials_are_refused(self, tmp_path, monkeypatch):
        monkeypatch.setattr(obj_objects, "MAX_GEOMETRIES", 30)
        (tmp_path / "mats.obj").write_text(many_objects_obj(40).replace("o part", "usemtl m"))
        with pytest.raises(gmesh.MeshError, match=r"mats\.obj: the OBJ uses 41 materials, more than the 30"):
            gloading.load_mesh(str(tmp_path / "mats.obj"))
        (tmp_path / "same.obj").write_text(many_objects_obj(40).replace("o part", "usemtl m\n#"))
        assert gloading.load_mesh(str(tmp_path / "same.obj")).num_faces == 160  # 40 statements, one material
        monkeypatch.setattr(obj_objects, "MAX_GEOMETRIES", 10_000)
        monkeypatch.setattr(obj_objects, "MAX_NAME_CLASHES", 100)
        with pytest.raises(gmesh.MeshError, match=r"41 materials with up to 820 name clashes"):
            gloading.load_mesh(str(tmp_path / "mats.obj"))


class TestDeepChain:
    def test_a_deep_node_chain_loads_in_near_linear_time(self, tmp_path):
        # before: each node's world transform walked the chain through multi_dot, whose ordering is cubic in the
        # chain's length (a 100-node chain took 8 s, 400 nodes would take tens of minutes)
        (tmp_path / "warm.gltf").write_text(chain_gltf(3))
        gloading.load_mesh(str(tmp_path / "warm.gltf"))
        small, large = tmp_path / "small.gltf", tmp_path / "large.gltf"
        small.write_text(chain_gltf(10))
        large.write_text(chain_gltf(400))
        _, mesh = _ratio_bound(small, large, 40)
        assert mesh.scene is not None and mesh.scene.num_parts == 400
        nodes = mesh.scene.nodes
        assert [n.name for n in nodes] == [f"n{d}" for d in range(400)]
        assert all(n.parent == ("" if d == 0 else f"n{d - 1}") for d, n in enumerate(nodes))
        expect = np.eye(4)
        for d, node in enumerate(nodes):
            expect = expect @ _local(d)
            assert np.allclose(np.reshape(node.local, (4, 4)), _local(d), atol=1e-6)
            assert np.allclose(np.reshape(node.world, (4, 4)), expect, atol=1e-6 * (d + 1)), node.name
        # the deepest triangle sits where the product of the chain's transforms puts it
        deepest = mesh.original_vertices().numpy()[mesh.faces[mesh.scene.face_part == 399].numpy()][0]
        tri = np.array([[0, 0, 0, 1], [1, 0, 0, 1], [0, 1, 0, 1]], dtype=np.float64)
        assert np.allclose(deepest, (expect @ tri.T).T[:, :3], atol=1e-4)

    def test_a_chain_with_one_mesh_at_its_end(self, tmp_path):
        (tmp_path / "end.gltf").write_text(chain_gltf(1000, every=0))
        t = time.perf_counter()
        mesh = gloading.load_mesh(str(tmp_path / "end.gltf"))
        assert time.perf_counter() - t < 30  # was far beyond 300 s at 500 nodes
        expect = functools.reduce(np.matmul, [_local(d) for d in range(1000)])  # multi_dot: cubic
        assert mesh.scene is None and np.allclose(mesh.original_vertices().numpy()[0], expect[:3, 3], atol=1e-3)

    def test_too_many_nodes_are_refused(self, tmp_path, monkeypatch):
        monkeypatch.setattr(scene_flatten, "MAX_SCENE_NODES", 50)
        (tmp_path / "deep.gltf").write_text(chain_gltf(60))
        with pytest.raises(gmesh.MeshError, match=r"deep\.gltf: the scene has 60 nodes, more than the supported 50"):
            gloading.load_mesh(str(tmp_path / "deep.gltf"))

    def test_instances_past_the_face_limit_are_refused_before_they_are_copied(self, tmp_path, monkeypatch):
        monkeypatch.setattr(gmesh.build, "MAX_FACES", 25)
        (tmp_path / "wide.gltf").write_text(chain_gltf(60))
        with pytest.raises(gmesh.MeshError, match=r"wide\.gltf: its nodes place more than the supported 25 faces "
                                                  r"in all \(instances counted, 26 placed so far\)"):
            gloading.load_mesh(str(tmp_path / "wide.gltf"))
