"""The objects and groups of an OBJ file (its ``o`` and ``g`` statements).

trimesh's OBJ loader merges every face of one material into one geometry and does not say which object or group a
face came from. Loaded with ``split_objects`` and ``split_groups`` it gives one geometry per (material, object,
group) state, but names them by joining those strings, which cannot be read back. This module reads the states
itself (one pass over the text) and tells which split geometry holds which, by the set of vertex positions each
uses.
"""

from __future__ import annotations

import math
import re
from array import array
from dataclasses import dataclass

import numpy as np

#: (material, object, group) of a face line; None where the file has not set one yet.
StateKey = tuple


@dataclass(frozen=True)
class ObjPart:
    """One (object, group) pair of an OBJ file that holds faces.

    Attributes:
        obj: the ``o`` name in force, or None before the first ``o``.
        group: the ``g`` name in force, or None before the first ``g``.
    """

    obj: str | None
    group: str | None


_NAMED = re.compile(r"^[og][ \t]+\S", re.MULTILINE)


def names_several_parts(text: str) -> bool:
    """Cheap test: does the file name at least two objects or groups (else there is nothing to keep apart)?"""
    names = set()
    for m in _NAMED.finditer(text):
        end = text.find("\n", m.start())
        names.add(text[m.start():end if end >= 0 else len(text)].strip())
        if len(names) > 1:
            return True
    return False


def _normalise(text: str) -> str:
    # the same clean-up trimesh applies before it splits the text (so both read the same statements)
    return text.replace("\r\n", "\n").replace("\\\n", "")


def scan_states(text: str) -> dict[StateKey, tuple[np.ndarray, int]]:
    """The vertex positions the faces of each (material, object, group) state use ((K, 3) float64, unique rows in
    sorted order) and how many triangles its faces make (a k-sided face makes k - 2, as trimesh triangulates).

    Statements persist until the next of their kind (an ``o`` does not reset the group), as in the OBJ
    specification and trimesh. Negative (relative) face indices are resolved. Lines that cannot be parsed are
    skipped here; trimesh reports them when it loads the file.
    """
    positions = array("d")
    used: dict[StateKey, array] = {}
    triangles: dict[StateKey, int] = {}
    material = obj = group = None
    for raw in _normalise(text).split("\n"):
        line = raw.strip()
        if line.startswith("v "):
            parts = line.split()
            try:
                positions.extend((float(parts[1]), float(parts[2]), float(parts[3])))
            except (IndexError, ValueError):
                positions.extend((math.nan,) * 3)
        elif line.startswith("f "):
            key = (material, obj, group)
            target = used.setdefault(key, array("q"))
            count = len(positions) // 3
            tokens = line.split()[1:]
            triangles[key] = triangles.get(key, 0) + max(len(tokens) - 2, 0)
            for token in tokens:
                try:
                    k = int(token.split("/", 1)[0])
                except ValueError:
                    continue
                k = k - 1 if k > 0 else count + k
                if 0 <= k < count:
                    target.append(k)
        elif line.startswith("usemtl"):
            material = line[6:].strip()
        elif raw.startswith(("o ", "g ")) and raw[2:].strip():  # a statement without a name sets nothing (trimesh)
            if raw[0] == "o":
                obj = raw[2:].strip()
            else:
                group = raw[2:].strip()
    points = np.frombuffer(positions, dtype=np.float64).reshape(-1, 3)
    return {key: (np.unique(points[np.unique(np.frombuffer(idx, dtype=np.int64))], axis=0), triangles[key])
            for key, idx in used.items()}


def match_geometries(geometries: dict, text: str) -> list[tuple[str, ObjPart]] | None:
    """Which (object, group) each of trimesh's split geometries holds, in the order the file first uses them.

    Args:
        geometries: name -> trimesh geometry, as loaded with ``split_objects=True, split_groups=True``.
        text: the OBJ file's text.
    Returns:
        (geometry name, :class:`ObjPart`) pairs, or None when some geometry matches no state (a file trimesh
        reads differently from this scan; the caller then keeps the file as one object).
    """
    have: dict[str, tuple[np.ndarray, int]] = {}
    for name, geom in geometries.items():
        verts = getattr(geom, "vertices", None)
        if verts is not None and len(getattr(geom, "faces", ())):
            have[name] = (np.unique(np.asarray(verts, dtype=np.float64), axis=0), len(geom.faces))
    out: list[tuple[str, ObjPart]] = []
    for key, (positions, triangles) in scan_states(text).items():
        hits = [n for n, (p, t) in have.items()
                if t == triangles and p.shape == positions.shape and np.array_equal(p, positions, equal_nan=True)]
        if len(hits) != 1:  # none, or several states alike in positions and size: cannot tell which is which
            return None
        del have[hits[0]]
        out.append((hits[0], ObjPart(key[1], key[2])))
    return out if not have else None
