"""Putting a mesh given on the command line where ComfyUI's ``GTexLoadMesh`` can read it: :func:`stage_mesh`.

A mesh inside the input folder is used in place; any other is copied, with the files it names inside its own folder
(an OBJ's MTL files and their textures, a glTF's buffers and images), into
``input/3d/genesistex_cli/<content hash>/``, so nothing is ever overwritten and the source is never moved or
changed. This only checks that the file exists and has a mesh suffix; reading the mesh is the node's job.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
from pathlib import Path

from ...gtex_core.loading.files import MeshFileError, companion_files
from ..errors import RunError

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
#: Where meshes given on the command line are copied, under the input folder (content-addressed: never clobbers).
STAGED_MESHES = "3d/genesistex_cli"

_log = logging.getLogger("genesistex")


def stage_mesh(host, mesh: str | Path) -> str:
    """The mesh as a path relative to the input folder: used in place when it is inside it, else copied (with the
    files it names, see :func:`companions`) into ``input/3d/genesistex_cli/<content hash>/`` (never overwriting)."""
    src = Path(mesh).expanduser().resolve()
    if not src.is_file():
        raise RunError(f"mesh file not found: {src}")
    if src.suffix.lower() not in MESH_SUFFIXES:
        raise RunError(f"{src}: unsupported mesh format {src.suffix!r} (use one of {', '.join(MESH_SUFFIXES)})")
    input_dir = Path(host.input_dir).resolve()
    if input_dir in src.parents:
        return src.relative_to(input_dir).as_posix()
    digest, files = mesh_files(src)
    dest = input_dir / STAGED_MESHES / digest
    dest.mkdir(parents=True, exist_ok=True)
    for f in files:
        target = dest / f.relative_to(src.parent)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, target)
    return (dest / src.name).relative_to(input_dir).as_posix()


def mesh_files(mesh: Path) -> tuple[str, list[Path]]:
    """The mesh file and its companions (:func:`companions`), mesh first, with a digest of their names and
    contents (16 hex digits): the name of the content-addressed folder they are copied, uploaded or sent into."""
    src = Path(mesh).resolve()
    files = [src] + companions(src)
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.relative_to(src.parent).as_posix().encode() + b"\0" + f.read_bytes())
    return digest.hexdigest()[:16], files


def companions(mesh: Path) -> list[Path]:
    """The files ``mesh`` names inside its own folder tree (:func:`~...gtex_core.loading.files.companion_files`); each
    reference that leaves it is skipped with a warning that names it: staging copies into the served input folder,
    so it must not copy arbitrary files there."""
    try:
        found, outside = companion_files(mesh)
    except MeshFileError as exc:
        raise RunError(str(exc)) from None
    for name in outside:
        _log.warning("%s: not copying %r: it lies outside the mesh's folder %s", mesh.name, name, mesh.parent)
    return found
