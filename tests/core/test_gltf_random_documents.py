"""Write-back over random valid documents: several meshes and primitives (triangle lists, strips, fans; indexed by
8-, 16- or 32-bit indices or not at all), accessor layouts (tight, interleaved, offset, normalized integer UVs),
a skin, one texture per material or one shared, and extras with nesting, unicode and numbers beyond a double. Each
comes back as valid JSON and valid glTF with every input accessor kept, on the keep and on the unwrap path."""

from __future__ import annotations

import io
import json
import random

import gltf_clients
import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import gltf as gdoc
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.gltf import accessors

SEEDS = range(10)
_BIG = "__BIG_NUMBER__"  # stands for 1e400 in the built JSON (valid JSON, beyond a double)


class _Doc:
    """A document under construction over one buffer."""

    def __init__(self, rng: random.Random):
        self.rng = rng
        self.data = bytearray()
        self.doc: dict = {"asset": {"version": "2.0", "generator": "random documents"}, "accessors": [],
                          "bufferViews": [], "meshes": [], "materials": [], "textures": [], "images": [],
                          "samplers": [{}], "nodes": [], "scenes": [{"nodes": []}], "scene": 0}

    def view(self, payload: bytes, stride: int | None = None, target: int | None = None) -> int:
        self.data += b"\0" * (-len(self.data) % 4)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(payload)}
        if stride:
            view["byteStride"] = stride
        if target:
            view["target"] = target
        self.doc["bufferViews"].append(view)
        self.data += payload
        return len(self.doc["bufferViews"]) - 1

    def accessor(self, view: int, component: int, count: int, kind: str, offset: int = 0, rows=None,
                 normalized: bool = False) -> int:
        acc = {"bufferView": view, "componentType": component, "count": count, "type": kind}
        if offset:
            acc["byteOffset"] = offset
        if normalized:
            acc["normalized"] = True
        if rows is not None:
            acc["min"] = [float(x) for x in rows.min(axis=0)]
            acc["max"] = [float(x) for x in rows.max(axis=0)]
        self.doc["accessors"].append(acc)
        return len(self.doc["accessors"]) - 1

    def attribute(self, rows: np.ndarray, component: int, kind: str, normalized: bool = False,
                  bounds: bool = False) -> int:
        """A vertex attribute of ``rows`` in a view of its own, rows padded to 4 bytes where shorter."""
        raw = np.ascontiguousarray(rows).reshape(len(rows), -1).view(np.uint8)
        width = -(-raw.shape[1] // 4) * 4
        padded = np.zeros((len(rows), width), np.uint8)
        padded[:, :raw.shape[1]] = raw
        view = self.view(padded.tobytes(), width if width != raw.shape[1] else None, 34962)
        return self.accessor(view, component, len(rows), kind, rows=rows if bounds else None, normalized=normalized)

    def image(self) -> int:
        from PIL import Image

        size = self.rng.choice([8, 16, 24])
        rgb = np.random.default_rng(self.rng.randrange(1 << 30)).integers(0, 256, (size, size + 8, 3), np.uint8)
        buf = io.BytesIO()
        Image.fromarray(rgb, "RGB").save(buf, format="PNG")
        self.doc["images"].append({"bufferView": self.view(buf.getvalue()), "mimeType": "image/png"})
        self.doc["textures"].append({"sampler": 0, "source": len(self.doc["images"]) - 1})
        return len(self.doc["textures"]) - 1


def _surface(rng: random.Random, mode: int, shift: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(positions (V, 3), uvs (V, 2) in glTF's v-down, triangle-list indices or None) for ``mode``."""
    k = rng.randint(3, 7)
    if mode == 6:  # a fan: centre, then a ring
        angle = np.linspace(0, 1.5 * np.pi, k + 1)
        pos = np.r_[[[0, 0, 0]], np.c_[np.cos(angle), np.sin(angle), np.zeros(k + 1)]]
    elif mode == 5:  # a strip: a ribbon, bottom and top alternating
        x = np.repeat(np.arange(k + 1), 2)
        pos = np.c_[x, np.tile([0, 1], k + 1), np.zeros(2 * (k + 1))]
    else:  # a grid of quads, indexed
        yy, xx = np.mgrid[0:k + 1, 0:k + 1]
        pos = np.c_[xx.ravel(), yy.ravel(), 0.1 * np.sin(xx.ravel())]
    pos = (pos + [shift, 0, 0]).astype(np.float32)
    span = np.ptp(pos[:, :2], axis=0)
    uv = ((pos[:, :2] - pos[:, :2].min(axis=0)) / np.where(span > 0, span, 1)).astype(np.float32)
    if mode != 4:
        return pos, uv, None
    q = np.arange(k * (k + 1)).reshape(k, k + 1)[:, :k].ravel()
    faces = np.c_[q, q + 1, q + k + 2, q, q + k + 2, q + k + 1].reshape(-1, 3)
    return pos, uv, faces.astype(np.int64)


def _primitive(d: _Doc, mode: int, shift: float, skinned: bool) -> dict:
    rng = d.rng
    pos, uv, faces = _surface(rng, mode, shift)
    n = len(pos)
    attrs: dict = {}
    layout = rng.choice(["tight", "interleaved", "offset"])
    uv_kind = rng.choice(["float", "u16", "u8"])
    uv_bytes = {"float": uv.astype(np.float32), "u16": np.round(uv * 65535).astype(np.uint16),
                "u8": np.round(uv * 255).astype(np.uint8)}[uv_kind]
    uv_component = {"float": 5126, "u16": 5123, "u8": 5121}[uv_kind]
    if layout == "interleaved":
        uv_row = uv_bytes.reshape(n, -1).view(np.uint8).reshape(n, -1)
        stride = 12 + -(-uv_row.shape[1] // 4) * 4
        rows = np.zeros((n, stride), np.uint8)
        rows[:, :12] = pos.view(np.uint8).reshape(n, 12)
        rows[:, 12:12 + uv_row.shape[1]] = uv_row
        view = d.view(rows.tobytes(), stride, 34962)
        attrs["POSITION"] = d.accessor(view, 5126, n, "VEC3", rows=pos)
        attrs["TEXCOORD_0"] = d.accessor(view, uv_component, n, "VEC2", 12, normalized=uv_kind != "float")
    else:
        pad = 16 if layout == "offset" else 0
        attrs["POSITION"] = d.accessor(d.view(bytes(pad) + pos.tobytes(), None, 34962), 5126, n, "VEC3", pad, pos)
        attrs["TEXCOORD_0"] = d.attribute(uv_bytes, uv_component, "VEC2", normalized=uv_kind != "float")
    if rng.random() < 0.5:
        normals = np.tile(np.array([0, 0, 1], np.float32), (n, 1))
        attrs["NORMAL"] = d.accessor(d.view(normals.tobytes(), None, 34962), 5126, n, "VEC3")
    if skinned:
        attrs["JOINTS_0"] = d.accessor(d.view(np.zeros((n, 4), np.uint8).tobytes(), None, 34962), 5121, n, "VEC4")
        weights = np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1))
        attrs["WEIGHTS_0"] = d.accessor(d.view(weights.tobytes(), None, 34962), 5126, n, "VEC4")
    prim: dict = {"attributes": attrs}
    if mode != 4:
        prim["mode"] = mode
    if faces is not None and rng.random() < 0.8:
        flat = faces.ravel()
        kind = rng.choice([k for k in (5121, 5123, 5125) if k != 5121 or n < 255])
        dtype = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32}[kind]
        prim["indices"] = d.accessor(d.view(flat.astype(dtype).tobytes(), None, 34963), kind, len(flat), "SCALAR")
    elif faces is not None:  # a non-indexed triangle list: the corners one after another
        for name in list(attrs):
            acc = d.doc["accessors"][attrs[name]]
            rows = accessors.accessor_rows(d.doc, bytes(d.data), attrs[name])[faces.ravel()]
            attrs[name] = d.attribute(rows, acc["componentType"], acc["type"], bool(acc.get("normalized")),
                                      bounds=name == "POSITION")
    return prim


def _extras(rng: random.Random, depth: int = 0):
    kind = rng.choice(["dict", "list", "text", "number", "flag"] if depth < 3 else ["text", "number", "flag"])
    if kind == "dict":
        return {f"k{i}-{rng.choice(['é', 'ß', '🦆', 'x'])}": _extras(rng, depth + 1) for i in range(rng.randint(0, 3))}
    if kind == "list":
        return [_extras(rng, depth + 1) for _ in range(rng.randint(0, 3))]
    if kind == "text":
        return rng.choice(["", "plain", "ünïcödé", "line\nbreak", "quote \" and \\", "🦆" * 3])
    if kind == "number":
        return rng.choice([0, -1, 2**40, 1.5e-300, 3.25, _BIG])
    return rng.choice([True, False, None])


def random_document(seed: int) -> bytes:
    """GLB bytes of one random valid document."""
    rng = random.Random(seed)
    d = _Doc(rng)
    per_material = rng.random() < 0.5
    shared = d.image()
    skinned = rng.random() < 0.5
    shift = 0.0
    for m in range(rng.randint(1, 3)):
        prims = []
        for _ in range(rng.randint(1, 2)):
            texture = d.image() if per_material else shared
            d.doc["materials"].append({"name": f"mat {len(d.doc['materials'])}", "extras": _extras(rng),
                                       "pbrMetallicRoughness": {"baseColorTexture": {"index": texture}}})
            prim = _primitive(d, rng.choice([4, 4, 5, 6]), shift, skinned and m == 0)
            prim["material"] = len(d.doc["materials"]) - 1
            prims.append(prim)
            shift += 10.0
        d.doc["meshes"].append({"name": f"mesh {m} {rng.choice(['', 'ü', '🦆'])}", "primitives": prims,
                                "extras": _extras(rng)})
        node = {"name": f"node {m}", "mesh": m}
        if skinned and m == 0:
            node["skin"] = 0  # a skinned mesh's node has no transform of its own (the validator warns)
        else:
            node["translation"] = [rng.uniform(-2, 2), 0.0, 0.0]
        d.doc["nodes"].append(node)
        d.doc["scenes"][0]["nodes"].append(len(d.doc["nodes"]) - 1)
    if skinned:
        d.doc["nodes"].append({"name": "joint"})
        d.doc["scenes"][0]["nodes"].append(len(d.doc["nodes"]) - 1)
        d.doc["skins"] = [{"joints": [len(d.doc["nodes"]) - 1]}]
    d.doc["extras"] = _extras(rng)
    d.doc["buffers"] = [{"byteLength": len(d.data) + (-len(d.data) % 4)}]
    text = json.dumps(d.doc, ensure_ascii=rng.random() < 0.5).replace(f'"{_BIG}"', "1e400").encode()
    text += b" " * (-len(text) % 4)
    binary = bytes(d.data) + b"\0" * (-len(d.data) % 4)
    import struct

    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(binary), 0x004E4942) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def _strict_json(glb: bytes) -> dict:
    """The JSON chunk parsed as strict JSON (NaN/Infinity refused), big numbers kept as text."""
    def refuse(token):
        raise AssertionError(f"not JSON: {token}")

    return json.loads(gdoc.document.glb_json(glb), parse_constant=refuse, parse_float=str)


def _values(doc: dict, binary: bytes, index: int) -> np.ndarray:
    rows = accessors.accessor_rows(doc, binary, index).astype(np.float64)
    acc = doc["accessors"][index]
    if acc.get("normalized"):
        rows = rows / {5121: 255.0, 5123: 65535.0}[acc["componentType"]]
    return rows


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Per seed: (the input path, its document, the keep path's and the unwrap path's GLB paths)."""
    folder = tmp_path_factory.mktemp("random")
    out = {}
    for seed in SEEDS:
        path = folder / f"doc{seed}.glb"
        path.write_bytes(random_document(seed))
        mesh = gloading.load_mesh(str(path))
        kept = gexport.export_mesh(mesh, torch.rand(32, 32, 3), str(folder), f"kept{seed}").paths[0]
        laid, _ = guv.ensure_uvs(mesh, "xatlas", guv.UnwrapOptions(texture_size=64))
        unwrapped = gexport.export_mesh(laid, torch.rand(32, 32, 3), str(folder), f"laid{seed}").paths[0]
        out[seed] = (path, kept, unwrapped)
    return out


def test_every_file_is_valid_gltf(exported):
    paths = [p for files in exported.values() for p in files]
    gltf_clients.assert_valid(*paths)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("route", ["kept", "unwrapped"])
def test_write_back_keeps_every_accessor_and_the_rest(exported, seed, route):
    path, kept, unwrapped = exported[seed]
    before_glb = path.read_bytes()
    before, before_bin = gdoc.parse_glb(before_glb)
    after_glb = open(kept if route == "kept" else unwrapped, "rb").read()
    strict = _strict_json(after_glb)  # valid JSON: no NaN or Infinity
    after, after_bin = gdoc.parse_glb(after_glb)
    assert len(after["accessors"]) >= len(before["accessors"])
    for k, acc in enumerate(before["accessors"]):
        got = _values(after, after_bin, k)
        want = _values(before, before_bin, k)
        assert got.shape == want.shape and np.allclose(got, want, atol=1e-6), (k, acc)
        if not acc.get("normalized"):  # plain data byte for byte (normalized UVs come back decoded as floats)
            assert np.array_equal(accessors.accessor_rows(after, after_bin, k),
                                  accessors.accessor_rows(before, before_bin, k)), (k, acc)
    for key in ("nodes", "skins", "scenes", "samplers"):
        assert after.get(key) == before.get(key), key
    assert [m["name"] for m in after["meshes"]] == [m["name"] for m in before["meshes"]]
    assert [m.get("extras") for m in after["meshes"]] == [m.get("extras") for m in before["meshes"]]
    assert after.get("extras") == before.get("extras")
    if "1e400" in gdoc.document.glb_json(before_glb).decode():
        assert "1e400" in gdoc.document.glb_json(after_glb).decode()  # the big number as the file wrote it
    painted = {p["material"] for m in after["meshes"] for p in m["primitives"]}
    assert all("baseColorTexture" in after["materials"][k]["pbrMetallicRoughness"] for k in painted)
    assert strict["asset"]["version"] == "2.0"


def test_the_documents_cover_what_they_claim():
    """The generator does build strips, fans, each index type, interleaved and normalized data, skins, per-material
    textures and big numbers (else the property would cover less than it says)."""
    seen: set = set()
    for seed in SEEDS:
        glb = random_document(seed)
        doc, _ = gdoc.parse_glb(glb)
        for mesh in doc["meshes"]:
            for prim in mesh["primitives"]:
                seen.add(("mode", prim.get("mode", 4)))
                if "indices" in prim:
                    seen.add(("index", doc["accessors"][prim["indices"]]["componentType"]))
        seen |= {("stride",) for v in doc["bufferViews"] if "byteStride" in v}
        seen |= {("normalized",) for a in doc["accessors"] if a.get("normalized")}
        seen |= {("skin",)} if doc.get("skins") else set()
        seen |= {("per material",)} if len(doc["images"]) > 2 else set()
        seen |= {("big",)} if b"1e400" in gdoc.document.glb_json(glb) else set()
    assert seen >= {("mode", 4), ("mode", 5), ("mode", 6), ("index", 5121), ("index", 5123), ("index", 5125),
                    ("stride",), ("normalized",), ("skin",), ("per material",), ("big",)}, seen


def test_a_copy_is_not_changed_by_loading(tmp_path):
    """Loading and exporting never touch the user's file."""
    path = tmp_path / "doc.glb"
    data = random_document(3)
    path.write_bytes(data)
    mesh = gloading.load_mesh(str(path))
    gexport.export_mesh(mesh, torch.rand(8, 8, 3), str(tmp_path), "x")
    assert path.read_bytes() == data
