"""The files a mesh file names: an OBJ's MTL files and their textures, a glTF's external buffers and images.

:func:`companion_files` splits them into those inside the mesh's own folder tree (safe to read, copy and hash) and
the references that leave it (``../``, absolute paths, links out), which callers skip and report.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from urllib.parse import unquote

from ..errors import GTexError


class MeshFileError(GTexError):
    """A mesh file whose references cannot be read (e.g. a .gltf that is not JSON)."""


def companion_files(mesh: Path) -> tuple[list[Path], list[str]]:
    """(existing files ``mesh`` names inside its folder tree, in file order; names of references outside it).

    A missing file inside the tree is left out of both (the loader says what is missing)."""
    mesh = Path(mesh)
    suffix = mesh.suffix.lower()
    refs = _obj_references(mesh) if suffix == ".obj" else _gltf_references(mesh) if suffix == ".gltf" else []
    root = mesh.parent.resolve()
    inside: list[Path] = []
    outside: list[str] = []
    for base, name in refs:
        path = (base / name).resolve()
        if root not in path.parents:
            outside.append(name)
        elif path.is_file() and path not in inside:
            inside.append(path)
    return inside, outside


def _obj_references(obj: Path) -> list[tuple[Path, str]]:
    """(folder, name) of each ``mtllib`` of an OBJ and each ``map_*`` texture of those MTLs (inside the tree)."""
    refs: list[tuple[Path, str]] = []
    root = obj.parent.resolve()
    for line in obj.read_text(errors="replace").splitlines():
        if not line.startswith("mtllib "):
            continue
        name = line[7:].strip()
        refs.append((obj.parent, name))
        mtl = (obj.parent / name).resolve()
        if root not in mtl.parents or not mtl.is_file():
            continue  # refused or missing: its textures are not read either
        for mline in mtl.read_text(errors="replace").splitlines():
            parts = mline.strip().split(None, 1)
            if len(parts) == 2 and parts[0].lower().startswith("map_"):
                refs += [(mtl.parent, tex) for tex in texture_map_names(parts[1])]
    return refs


#: The options of an MTL texture statement (``map_Kd -s 1 1 1 -bm 0.5 file.png``), from the MTL specification:
#: (fewest values, most values, numeric); ``-o``/``-s``/``-t`` take one to three numbers, ``-clamp on`` a word.
_MAP_OPTIONS = {"-blendu": (1, 1, False), "-blendv": (1, 1, False), "-bm": (1, 1, True), "-boost": (1, 1, True),
                "-cc": (1, 1, False), "-clamp": (1, 1, False), "-imfchan": (1, 1, False), "-mm": (2, 2, True),
                "-o": (1, 3, True), "-s": (1, 3, True), "-t": (1, 3, True), "-texres": (1, 1, True),
                "-type": (1, 1, False)}


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def texture_map_names(argument: str) -> list[str]:
    """The file names a texture statement's ``argument`` (what follows ``map_Kd``) can mean, first the one trimesh
    loads, without duplicates.

    trimesh takes the whole rest of the line as the file name (spaces, and anything that looks like an option,
    included), so ``map_Kd my mesh -x.png`` is the file ``my mesh -x.png``. Readers that know the options
    (Blender's, the MTL specification) first skip the leading ones, each with its values (``-bm 1``,
    ``-s 1 1 1``), and take the rest of the line, spaces included, as the file name: ``-bm 1 tex/a b.png`` is
    ``tex/a b.png``. Only leading options count; a ``-`` later in the name is part of it."""
    text = argument.strip()
    tokens = [(m.group(), m.end()) for m in re.finditer(r"\S+", text)]
    start, i = 0, 0
    while i < len(tokens) and tokens[i][0].lower() in _MAP_OPTIONS:
        low, high, numeric = _MAP_OPTIONS[tokens[i][0].lower()]
        j = i + 1
        while j < len(tokens) and j - i - 1 < high and (not numeric or _is_number(tokens[j][0])):
            j += 1
        if j - i - 1 < low:
            break  # an option without its values: not an option, the name starts here
        start, i = tokens[j - 1][1], j
    names = [text] if text else []
    name = text[start:].strip()
    if name and name not in names:
        names.append(name)
    return names


def _gltf_references(gltf: Path) -> list[tuple[Path, str]]:
    """(folder, name) of each external ``uri`` of a glTF's buffers and images (data: URIs are inside the file)."""
    try:
        doc = json.loads(gltf.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MeshFileError(f"{gltf}: not a glTF JSON file ({exc})") from None
    refs = []
    for key in ("buffers", "images"):
        for entry in doc.get(key, []) if isinstance(doc, dict) else []:
            uri = entry.get("uri") if isinstance(entry, dict) else None
            if isinstance(uri, str) and uri and not uri.startswith("data:"):
                refs.append((gltf.parent, unquote(uri)))
    return refs


def contained_resolver(mesh: Path, refused: list[str]):
    """A trimesh resolver that reads the files a mesh names only from inside the mesh's folder tree, whatever the
    trimesh version (before 5, trimesh's own followed ``../`` and absolute paths). Each name it refuses because
    it leaves the folder is appended to ``refused`` (for the loader's notes)."""
    import trimesh

    class ContainedResolver(trimesh.resolvers.Resolver):
        def __init__(self, root: Path, folder: Path):
            self.root, self.parent = root, folder
            self.file_path, self.file_name = str(mesh), mesh.name  # read by some trimesh loaders

        def _path(self, name: str) -> Path | None:
            path = (self.parent / name.strip()).resolve()
            return path if path.is_relative_to(self.root) else None

        def get(self, key: str) -> bytes:
            escaped = False
            for candidate in (key.strip(), key.strip().lstrip("/")):
                path = self._path(candidate)
                if path is None:
                    escaped = True
                elif path.is_file():
                    return path.read_bytes()
            if escaped and key not in refused:
                refused.append(key)
            raise FileNotFoundError(key)

        def write(self, name: str, data) -> None:
            raise PermissionError(f"loading {mesh.name} does not write files ({name})")

        def namespaced(self, namespace: str):
            return ContainedResolver(self.root, self.parent / namespace)

        def keys(self):
            for path in self.root.rglob("*"):
                if path.is_file():
                    yield path.relative_to(self.parent).as_posix() if path.is_relative_to(self.parent) else ""

    root = Path(mesh).resolve().parent
    return ContainedResolver(root, root)
