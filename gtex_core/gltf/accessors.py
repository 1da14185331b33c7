"""glTF accessors as arrays: reading a plain accessor's rows, and appending new accessors to the one buffer.

The pieces the re-indexing, the normals write-back and the decoding of compressed and quantized geometry share:
the component types, the element widths, and the byte layout rules (vertex elements on 4-byte boundaries, every
new bufferView on a 16-byte one so that any component type stays aligned).
"""

from __future__ import annotations

import numpy as np

from ..errors import GTexError

COMPONENT_TYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32,
                   5126: np.float32}
WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
INDEX_TYPES = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
FLOAT = 5126
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class AccessorError(GTexError):
    """An accessor whose data cannot be read as rows (sparse, without data, a matrix type, past its buffer)."""


def _packed(binary: bytes, view: dict, offset: int, dtype: np.dtype, width: int, count: int) -> np.ndarray:
    """(count, width) rows of ``dtype`` at ``offset`` in ``view`` (strided when the view says so)."""
    item = dtype.itemsize * width
    stride = int(view.get("byteStride", item))
    start = int(view.get("byteOffset", 0)) + offset
    end = start + max(stride * (count - 1) + item, 0)
    if count and (stride < item or end > min(len(binary), start - offset + int(view.get("byteLength", 0)))):
        raise AccessorError(f"{count} elements of {item} bytes every {stride} do not fit their bufferView")
    raw = np.frombuffer(binary, dtype=np.uint8, count=end - start, offset=start)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(count, item), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def accessor_rows(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """(count, width) array of a SCALAR/VECn accessor in its stored component type: its bufferView's rows (zeros
    without one, as glTF defines), with its sparse substitutions applied.

    Raises:
        AccessorError: a matrix or unknown type, data past its bufferView, sparse indices out of range.
    """
    acc = doc["accessors"][index]
    if acc.get("type") not in WIDTHS or acc.get("componentType") not in COMPONENT_TYPES:
        raise AccessorError(f"accessor {index} is of type {acc.get('type')}/{acc.get('componentType')}")
    dtype, width = np.dtype(COMPONENT_TYPES[acc["componentType"]]), WIDTHS[acc["type"]]
    count = int(acc["count"])
    views = doc.get("bufferViews") or []
    try:
        if isinstance(acc.get("bufferView"), int):
            rows = _packed(binary, views[acc["bufferView"]], int(acc.get("byteOffset", 0)), dtype, width, count)
        else:
            rows = np.zeros((count, width), dtype)
        sparse = acc.get("sparse")
        if sparse:
            rows = rows.copy()
            n = int(sparse["count"])
            ind = sparse["indices"]
            at = _packed(binary, views[ind["bufferView"]], int(ind.get("byteOffset", 0)),
                         np.dtype(INDEX_TYPES[ind["componentType"]]), 1, n).reshape(-1).astype(np.int64)
            val = sparse["values"]
            values = _packed(binary, views[val["bufferView"]], int(val.get("byteOffset", 0)), dtype, width, n)
            if n and (at.min() < 0 or at.max() >= count):
                raise AccessorError(f"accessor {index}: a sparse index past its {count} elements")
            rows[at] = values
    except (KeyError, IndexError, TypeError) as exc:
        raise AccessorError(f"accessor {index}: its data is not laid out as glTF says ({exc})") from None
    except ValueError as exc:
        raise AccessorError(f"accessor {index}: its data does not fit its buffer ({exc})") from None
    return rows


class AccessorBuffer:
    """The document's one binary buffer growing by new accessors (each in a bufferView of its own)."""

    def __init__(self, doc: dict, binary: bytes):
        self.doc, self.source, self.data = doc, binary, bytearray(binary)

    def add(self, rows: np.ndarray, component: int, kind: str, target: int, normalized: bool = False,
            bounds: bool = False) -> int:
        """The index of a new accessor of ``rows`` ((count, width)) stored as ``component``."""
        acc: dict = {"componentType": component, "type": kind}
        if normalized:
            acc["normalized"] = True
        if bounds and len(rows):
            acc["min"] = acc["max"] = []
        accessors = self.doc.setdefault("accessors", [])
        accessors.append(acc)
        self.refill(len(accessors) - 1, rows, component, target)
        return len(accessors) - 1

    def refill(self, index: int, rows: np.ndarray, component: int, target: int = ARRAY_BUFFER) -> None:
        """Accessor ``index`` given ``rows`` ((count, width)) stored as ``component`` in a bufferView of their own,
        in place: its other fields (type, name, extras, normalisation) stay, a sparse part is dropped (``rows`` is
        the whole data), and bounds it had are those of ``rows``."""
        rows = np.ascontiguousarray(rows, dtype=COMPONENT_TYPES[component])
        item = rows.dtype.itemsize * rows.shape[1]
        stride = -(-item // 4) * 4  # vertex attribute elements start on 4-byte boundaries
        raw = rows.view(np.uint8).reshape(len(rows), item)
        if stride != item and target == ARRAY_BUFFER:
            raw = np.concatenate([raw, np.zeros((len(rows), stride - item), np.uint8)], axis=1)
        self.data += b"\0" * (-len(self.data) % 16)
        view = {"buffer": 0, "byteOffset": len(self.data), "byteLength": int(raw.size), "target": target}
        if stride != item and target == ARRAY_BUFFER:
            view["byteStride"] = stride
        self.data += raw.tobytes()
        views = self.doc.setdefault("bufferViews", [])
        views.append(view)
        acc = self.doc["accessors"][index]
        acc.pop("byteOffset", None)
        acc.pop("sparse", None)
        acc.update(bufferView=len(views) - 1, componentType=component, count=len(rows))
        if ("min" in acc or "max" in acc) and len(rows):
            cast = float if component == FLOAT else int
            acc["min"] = [cast(x) for x in rows.min(axis=0)]
            acc["max"] = [cast(x) for x in rows.max(axis=0)]

    def gather(self, index: int, rows: np.ndarray) -> int:
        """A new accessor of the file's accessor ``index``'s rows ``rows`` (its type, normalisation; bounds where
        it had them)."""
        acc = self.doc["accessors"][index]
        data = accessor_rows(self.doc, self.source, index)[rows]
        return self.add(data, acc["componentType"], acc["type"], ARRAY_BUFFER, bool(acc.get("normalized")),
                        bounds="min" in acc or "max" in acc)
