"""Putting a mesh given on the command line where ComfyUI's ``GTexLoadMesh`` can read it: :func:`stage_mesh`.

A mesh inside the input folder is used in place; any other is copied, with an OBJ's MTL files and the textures they
name, into ``input/3d/genesistex_cli/<content hash>/``, so nothing is ever overwritten and the source is never moved
or changed. This only checks that the file exists and has a mesh suffix; reading the mesh is the node's job.
"""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

from .errors import RunError

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb", ".gltf")
#: Where meshes given on the command line are copied, under the input folder (content-addressed: never clobbers).
STAGED_MESHES = "3d/genesistex_cli"


def stage_mesh(host, mesh: str | Path) -> str:
    """The mesh as a path relative to the input folder: used in place when it is inside it, else copied (with an
    OBJ's MTL and textures) into ``input/3d/genesistex_cli/<content hash>/`` (never overwriting anything)."""
    src = Path(mesh).expanduser().resolve()
    if not src.is_file():
        raise RunError(f"mesh file not found: {src}")
    if src.suffix.lower() not in MESH_SUFFIXES:
        raise RunError(f"{src}: unsupported mesh format {src.suffix!r} (use one of {', '.join(MESH_SUFFIXES)})")
    input_dir = Path(host.input_dir).resolve()
    if input_dir in src.parents:
        return src.relative_to(input_dir).as_posix()
    files = [src] + obj_companions(src)
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    dest = input_dir / STAGED_MESHES / digest.hexdigest()[:16]
    dest.mkdir(parents=True, exist_ok=True)
    for f in files:
        target = dest / f.relative_to(src.parent) if src.parent in f.parents else dest / f.name
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, target)
    return (dest / src.name).relative_to(input_dir).as_posix()


def obj_companions(obj: Path) -> list[Path]:
    """The MTL files an OBJ names and the texture files those name (that exist)."""
    if obj.suffix.lower() != ".obj":
        return []
    out = []
    for line in obj.read_text(errors="replace").splitlines():
        if line.startswith("mtllib "):
            mtl = (obj.parent / line[7:].strip()).resolve()
            if mtl.is_file() and mtl not in out:
                out.append(mtl)
                for mline in mtl.read_text(errors="replace").splitlines():
                    parts = mline.strip().split(None, 1)
                    if len(parts) == 2 and parts[0].lower().startswith("map_"):
                        tex = (mtl.parent / parts[1].split()[-1] if " -" in parts[1] else
                               mtl.parent / parts[1].strip()).resolve()
                        if tex.is_file() and tex not in out:
                            out.append(tex)
    return out
