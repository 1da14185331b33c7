"""meshopt-compressed bufferViews (``EXT_meshopt_compression``, the default of ``gltf-transform optimize``) decoded
after the extension's bitstream and filter appendices.

No compiled decoder installs everywhere without a compiler, so this is numpy and Python: the attribute codec
(mode 0: per-byte zigzag deltas in groups of 16 with 0/2/4/8-bit sentinel packing, blocks of at most 256 elements,
a verbatim baseline element in the 32-byte tail), the triangle codec (mode 1: one code byte per triangle against
a 16-entry edge FIFO and vertex FIFO, LEB128 extras, a 16-byte auxiliary table), the index codec (mode 2: LEB128
deltas against two baselines) and the octahedral, quaternion and exponential filters. Decoding runs in a Python
loop per group of 16 bytes and per triangle: about a second per million vertex bytes here.
"""

from __future__ import annotations

import numpy as np

from ..errors import GTexError

MODES = ("ATTRIBUTES", "TRIANGLES", "INDICES")
FILTERS = ("NONE", "OCTAHEDRAL", "QUATERNION", "EXPONENTIAL")


class MeshoptError(GTexError, ValueError):
    """Data that is not the meshopt stream its bufferView declares."""


def _unzigzag(v: np.ndarray) -> np.ndarray:
    v = v.astype(np.int64)
    return np.where(v & 1, ~(v >> 1), v >> 1)


def _take(buf: np.ndarray, at: int, n: int, end: int) -> np.ndarray:
    if at + n > end:
        raise MeshoptError("the stream ends before its data does")
    return buf[at:at + n]


def _group(buf: np.ndarray, at: int, bits: int, end: int) -> tuple[np.ndarray, int]:
    """16 byte deltas of one group in header mode ``bits`` starting at ``at``, and the position after them."""
    if bits == 0:
        return np.zeros(16, np.uint8), at
    if bits == 3:
        return _take(buf, at, 16, end), at + 16
    width = 2 if bits == 1 else 4
    size = 16 * width // 8
    packed = _take(buf, at, size, end)
    if width == 2:  # most significant bits first within each byte
        values = np.stack([(packed >> 6) & 3, (packed >> 4) & 3, (packed >> 2) & 3, packed & 3], 1).reshape(-1)
    else:
        values = np.stack([packed >> 4, packed & 15], 1).reshape(-1)
    sentinel = values == (1 << width) - 1
    extra = int(sentinel.sum())
    values = values.astype(np.uint8)
    values[sentinel] = _take(buf, at + size, extra, end)
    return values, at + size + extra


def decode_attributes(data: bytes, count: int, stride: int) -> np.ndarray:
    """(count, stride) uint8 elements of a mode-0 stream."""
    buf = np.frombuffer(data, np.uint8)
    tail = max(stride, 32)
    end = len(buf) - tail
    if stride <= 0 or stride > 256 or stride % 4 or end < 1 or buf[0] != 0xA0:
        raise MeshoptError(f"not an attribute stream of {stride}-byte elements (header {buf[:1].tobytes()!r})")
    last = buf[len(buf) - stride:].astype(np.int64)
    out = np.empty((count, stride), np.uint8)
    block = min((8192 // stride) & ~15, 256)
    at, done = 1, 0
    while done < count:
        n = min(block, count - done)
        groups = (n + 15) // 16
        for k in range(stride):
            header = _take(buf, at, (groups + 3) // 4, end)
            at += len(header)
            deltas = np.empty(groups * 16, np.uint8)
            for g in range(groups):
                bits = (int(header[g >> 2]) >> ((g & 3) * 2)) & 3
                deltas[g * 16:(g + 1) * 16], at = _group(buf, at, bits, end)
            values = (last[k] + np.cumsum(_unzigzag(deltas[:n]))) & 0xFF
            out[done:done + n, k] = values
            last[k] = values[-1]
        done += n
    if at != end:
        raise MeshoptError(f"{end - at} bytes of the attribute stream are left over")
    return out


class _Reader:
    """LEB128 values and zigzag index deltas from the extra data of the index codecs."""

    def __init__(self, data: bytes, at: int, end: int):
        self.data, self.at, self.end, self.last = data, at, end, 0

    def byte(self) -> int:
        if self.at >= self.end:
            raise MeshoptError("the index stream ends before its data does")
        self.at += 1
        return self.data[self.at - 1]

    def varint(self) -> int:
        value, shift = 0, 0
        while True:
            b = self.byte()
            value |= (b & 0x7F) << shift
            shift += 7
            if b < 0x80:
                return value
            if shift > 35:
                raise MeshoptError("a LEB128 value runs past 32 bits")

    def index(self) -> int:
        v = self.varint()
        self.last = (self.last + (~(v >> 1) if v & 1 else v >> 1)) & 0xFFFFFFFF
        return self.last


def decode_triangles(data: bytes, count: int) -> np.ndarray:
    """(count,) uint32 indices of a mode-1 stream (a triangle list)."""
    tris = count // 3
    end = len(data) - 16
    if count % 3 or end < 1 + tris or data[0] != 0xE1:
        raise MeshoptError(f"not a triangle stream of {count} indices (header {data[:1]!r})")
    aux = data[end:]
    read = _Reader(data, 1 + tris, end)
    edges = [(0, 0)] * 16
    verts = [0] * 16
    state = {"edge": 0, "vert": 0, "next": 0}
    out = np.empty(count, np.uint32)

    def edge(x: int) -> tuple[int, int]:
        return edges[(state["edge"] - 1 - x) & 15]

    def vertex(y: int) -> int:
        return verts[(state["vert"] - 1 - y) & 15]

    def push_edge(a: int, b: int) -> None:
        edges[state["edge"] & 15] = (a, b)
        state["edge"] += 1

    def push_vertex(v: int) -> None:
        verts[state["vert"] & 15] = v
        state["vert"] += 1

    def fresh() -> int:
        state["next"] += 1
        return state["next"] - 1

    for t in range(tris):
        code = data[1 + t]
        x, y = code >> 4, code & 15
        if x < 15:
            a, b = edge(x)
            if y == 0:
                c = fresh()
            elif y < 13:
                c = vertex(y)
            elif y < 15:
                c = read.last = (read.last + (1 if y == 14 else -1)) & 0xFFFFFFFF
            else:
                c = read.index()
            if y == 0 or y >= 13:
                push_vertex(c)
            push_edge(c, b)
            push_edge(a, c)
        else:
            explicit = y >= 14
            zw = read.byte() if explicit else aux[y]
            if explicit and zw == 0:
                state["next"] = 0
            z, w = zw >> 4, zw & 15
            a = fresh() if (not explicit or code == 0xFE) else read.index()
            b = fresh() if z == 0 else (read.index() if explicit and z == 15 else vertex(z - 1))
            c = fresh() if w == 0 else (read.index() if explicit and w == 15 else vertex(w - 1))
            push_edge(b, a)
            push_edge(c, b)
            push_edge(a, c)
            push_vertex(a)
            if z == 0 or (explicit and z == 15):
                push_vertex(b)
            if w == 0 or (explicit and w == 15):
                push_vertex(c)
        out[3 * t:3 * t + 3] = (a, b, c)
    if read.at != end:
        raise MeshoptError(f"{end - read.at} bytes of the triangle stream are left over")
    return out


def decode_indices(data: bytes, count: int) -> np.ndarray:
    """(count,) uint32 indices of a mode-2 stream."""
    end = len(data) - 4
    if end < 1 or data[0] != 0xD1:
        raise MeshoptError(f"not an index stream (header {data[:1]!r})")
    read = _Reader(data, 1, end)
    last = [0, 0]
    out = np.empty(count, np.uint32)
    for i in range(count):
        v = read.varint()
        base, d = v & 1, v >> 1
        last[base] = (last[base] + (~(d >> 1) if d & 1 else d >> 1)) & 0xFFFFFFFF
        out[i] = last[base]
    if read.at != end:
        raise MeshoptError(f"{end - read.at} bytes of the index stream are left over")
    return out


def _octahedral(raw: np.ndarray, stride: int) -> np.ndarray:
    kind, top = (np.int8, 127.0) if stride == 4 else (np.int16, 32767.0)
    v = raw.view(kind).reshape(-1, 4).astype(np.float32)
    one = np.where(v[:, 2] == 0, 1, v[:, 2])
    x, y = v[:, 0] / one, v[:, 1] / one
    z = 1.0 - np.abs(x) - np.abs(y)
    t = np.minimum(z, 0.0)
    x, y = x - np.copysign(t, x), y - np.copysign(t, y)
    length = np.sqrt(x * x + y * y + z * z)
    length = np.where(length == 0, 1, length)
    out = v.copy()
    out[:, 0], out[:, 1], out[:, 2] = np.round(x / length * top), np.round(y / length * top), np.round(z / length * top)
    return out.astype(kind).view(np.uint8).reshape(raw.shape)


def _quaternion(raw: np.ndarray) -> np.ndarray:
    v = raw.view(np.int16).reshape(-1, 4).astype(np.int32)
    one = (v[:, 3] | 3).astype(np.float32)
    xyz = v[:, :3].astype(np.float32) / one[:, None] * np.float32(1 / np.sqrt(2.0))
    w = np.sqrt(np.maximum(0.0, 1.0 - (xyz * xyz).sum(1)))
    largest = v[:, 3] & 3
    out = np.empty_like(v)
    rows = np.arange(len(v))
    for k in range(3):
        out[rows, (largest + 1 + k) % 4] = np.round(xyz[:, k] * 32767.0)
    out[rows, largest] = np.round(w * 32767.0)
    return out.astype(np.int16).view(np.uint8).reshape(raw.shape)


def _exponential(raw: np.ndarray) -> np.ndarray:
    v = raw.view(np.int32).reshape(-1)
    exponent = v >> 24
    mantissa = (v << 8) >> 8
    return np.ldexp(mantissa.astype(np.float64), exponent).astype(np.float32).view(np.uint8).reshape(raw.shape)


def decode_view(data: bytes, count: int, stride: int, mode: str, filter_name: str = "NONE") -> bytes:
    """The ``count * stride`` bytes a compressed bufferView stands for.

    Raises:
        MeshoptError: an unknown mode or filter, a stride the mode or filter does not allow, damaged data.
    """
    if mode not in MODES or filter_name not in FILTERS:
        raise MeshoptError(f"unknown meshopt mode {mode!r} or filter {filter_name!r}")
    if mode == "ATTRIBUTES":
        raw = decode_attributes(data, count, stride).reshape(-1)
        if filter_name == "OCTAHEDRAL" and stride in (4, 8):
            raw = _octahedral(raw, stride)
        elif filter_name == "QUATERNION" and stride == 8:
            raw = _quaternion(raw)
        elif filter_name == "EXPONENTIAL" and stride % 4 == 0:
            raw = _exponential(raw)
        elif filter_name != "NONE":
            raise MeshoptError(f"the {filter_name} filter does not take {stride}-byte elements")
        return raw.tobytes()
    if stride not in (2, 4) or filter_name != "NONE":
        raise MeshoptError(f"{mode} data of {stride}-byte indices with filter {filter_name}")
    indices = decode_triangles(data, count) if mode == "TRIANGLES" else decode_indices(data, count)
    return indices.astype(np.uint16 if stride == 2 else np.uint32).tobytes()
