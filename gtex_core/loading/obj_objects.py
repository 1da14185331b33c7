"""The objects and groups of an OBJ file (its ``o`` and ``g`` statements).

trimesh's OBJ loader merges every face of one material into one geometry and does not say which object or group a
face came from. Loaded with ``split_objects`` and ``split_groups`` it gives one geometry per (material, object,
group) state, but names them by joining those strings, which cannot be read back. This module reads the states
itself (one pass over the text) and tells which split geometry holds which, by the set of vertex positions each
uses.

trimesh's OBJ loader is not linear in the number of geometries it builds: every geometry scans all the file's
vertices (geometries x vertices) and a geometry whose name another already has tries ``name_1``, ``name_2``, ...
in turn (quadratic in the clashes: 10 000 materials under one name took 48 s). :func:`loader_refusal` tells,
before trimesh reads a file, when a split (or the file itself) would pass the caps below.
"""

from __future__ import annotations

import math
import re
from array import array
from collections import Counter
from dataclasses import dataclass

import numpy as np

#: (material, object, group) of a face line; None where the file has not set one yet.
StateKey = tuple

#: Most geometries (one per (material, object, group) state that holds faces) an OBJ is read as.
MAX_GEOMETRIES = 10_000
#: Most geometries x vertices a file is read with (trimesh masks every vertex of the file per geometry, about
#: 6 ns each here: 1e10 is about a minute) ...
MAX_GEOMETRY_VERTICES = 10_000_000_000
#: ... and split by its objects (past this the file is read unsplit, as one object).
MAX_SPLIT_GEOMETRY_VERTICES = 1_000_000_000
#: Most name clashes trimesh resolves one candidate at a time: the sum of k (k - 1) / 2 over geometries sharing
#: one name k times (5 M candidates took about 3 s).
MAX_NAME_CLASHES = 5_000_000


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


def count_vertices(text: str) -> int:
    """How many ``v`` lines the text has (a C-speed count: lines indented or separated by a tab are not seen)."""
    return text.count("\nv ") + text.startswith("v ")


def loader_refusal(geometries: int, clashes: int, vertices: int, what: str = "parts",
                   max_product: int = MAX_GEOMETRY_VERTICES) -> str | None:
    """Why reading an OBJ as ``geometries`` geometries (``what``; ``clashes`` possible name clashes, see
    MAX_NAME_CLASHES) over ``vertices`` vertices would not be near-linear in trimesh: a phrase naming the
    numbers and the cap passed, or None when it is within the caps."""
    if geometries > MAX_GEOMETRIES:
        return f"{geometries} {what}, more than the {MAX_GEOMETRIES} supported"
    if geometries * vertices > max_product:
        return (f"{geometries} {what} over {vertices} vertices ({what} x vertices = {geometries * vertices:.3g}, "
                f"more than the {max_product:.0e} supported)")
    if clashes > MAX_NAME_CLASHES:
        return (f"{geometries} {what} with up to {clashes} name clashes for the loader to resolve, more than the "
                f"{MAX_NAME_CLASHES} supported")
    return None


def split_refusal(states: dict[StateKey, tuple[np.ndarray, int]], vertices: int) -> str | None:
    """:func:`loader_refusal` for reading a file split into ``states`` (from :func:`scan_states`): trimesh names
    each by its object and group (materials too when the file's MTL has several, which is not counted here)."""
    names = Counter("_".join(x for x in (obj, group) if x is not None) for _, obj, group in states)
    return loader_refusal(len(states), sum(k * (k - 1) // 2 for k in names.values()), vertices,
                          "object/group/material parts", MAX_SPLIT_GEOMETRY_VERTICES)


_USEMTL = re.compile(r"^[ \t]*usemtl[ \t]*(.*?)[ \t]*$", re.MULTILINE)


def material_refusal(text: str, vertices: int) -> str | None:
    """:func:`loader_refusal` for reading a file unsplit, as one geometry per material it uses (counted from its
    ``usemtl`` statements; they may all be named alike, as trimesh names them by the MTL's count)."""
    upper = text.count("usemtl") + 1
    if loader_refusal(upper, upper * (upper - 1) // 2, vertices) is None:
        return None  # the common case, without a regular-expression pass over a large file
    n = len(set(_USEMTL.findall(text))) + 1
    return loader_refusal(n, n * (n - 1) // 2, vertices, "materials")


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


def match_geometries(geometries: dict, text: str,
                     states: dict[StateKey, tuple[np.ndarray, int]] | None = None) -> list[tuple[str, ObjPart]] | None:
    """Which (object, group) each of trimesh's split geometries holds, in the order the file first uses them.

    Linear in the number of geometries: each is looked up by its positions and triangle count.

    Args:
        geometries: name -> trimesh geometry, as loaded with ``split_objects=True, split_groups=True``.
        text: the OBJ file's text.
        states: ``scan_states(text)`` when the caller has it already.
    Returns:
        (geometry name, :class:`ObjPart`) pairs, or None when some geometry matches no state (a file trimesh
        reads differently from this scan; the caller then keeps the file as one object).
    """
    # Geometries alike in (triangles, positions) share one bucket: one dict lookup per state instead of a
    # comparison with every geometry (2 M array_equal calls for 5000 objects). The key's bytes compare like
    # np.array_equal(..., equal_nan=True): -0.0 is 0.0 and every NaN is one NaN.
    have: dict[tuple, list[str]] = {}
    for name, geom in geometries.items():
        verts = getattr(geom, "vertices", None)
        if verts is not None and len(getattr(geom, "faces", ())):
            have.setdefault(_signature(np.unique(np.asarray(verts, dtype=np.float64), axis=0), len(geom.faces)),
                            []).append(name)
    out: list[tuple[str, ObjPart]] = []
    for key, (positions, triangles) in (scan_states(text) if states is None else states).items():
        hits = have.get(_signature(positions, triangles), [])
        if len(hits) != 1:  # none, or several states alike in positions and size: cannot tell which is which
            return None
        out.append((hits.pop(), ObjPart(key[1], key[2])))
    return out if not any(have.values()) else None


def _signature(positions: np.ndarray, triangles: int) -> tuple:
    """A hashable key equal for two (positions, triangles) exactly when the triangle counts are equal and the
    positions are ``np.array_equal(a, b, equal_nan=True)``."""
    canon = np.ascontiguousarray(positions, dtype=np.float64) + 0.0  # -0.0 + 0.0 is 0.0
    canon[np.isnan(canon)] = np.nan  # one NaN bit pattern
    return triangles, canon.shape, canon.tobytes()
