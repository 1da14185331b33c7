"""Export a textured mesh as GLB (and optionally OBJ + MTL + PNG) in the user's original units.

Files are written under an output folder only, with a ComfyUI-style counter (``prefix_00001_.glb``); an existing
file is never overwritten (the final name is claimed atomically with a hard link) and a crash mid-write leaves no
partial file under the final name. (About 550 lines on purpose: GLB, OBJ and the sidecar share the counter, the
name checks and the atomic never-overwrite claim, one unit; the write-back itself is :mod:`.gltf_document`.)

Beside the GLB an export can write a small JSON sidecar, ``prefix_00001_.genesistex.json`` (same counter, same
never-overwrite rule), recording how the texture was painted: the texture size and the camera sets of the painting
stages (sampling first, then inpainting), so a quality report can rebuild the coverage without the workflow
(:func:`sidecar_data`, :func:`read_sidecar`)::

    {"format": "genesistex-export", "version": 1, "texture_size": [T, T],
     "painting_cameras": [{"stage": "sampling", "name": "paper", "width": 512, "height": 512,
                           "views": [[0.0, 0.0], [0.0, 90.0], ...], "projection": "perspective",
                           "fov": 40.0, "distance": 0.0, "ortho_half_height": 1.1}, ...]}
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import tempfile
import typing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import LOGGER_NAME, gltf_document, gltf_reindex
from . import object_textures as gobject_textures
from .cameras import CameraSet, make_camera_set
from .errors import GTexError
from .mesh import GTexMesh

log = logging.getLogger(LOGGER_NAME)

SIDECAR_EXT = "genesistex.json"
SIDECAR_FORMAT = "genesistex-export"
SIDECAR_VERSION = 1


class ExportError(GTexError):
    """Invalid export request; the message names the input and the fix."""


#: Longest file name part of a prefix: 255 bytes less the counter and the longest suffix (``_00001_.genesistex.json``).
NAME_BYTES = 200
#: The longest name an export appends to the file name part of a prefix (the sidecar's; the counter can grow).
_LONGEST_SUFFIX = f"_00001_.{SIDECAR_EXT}"
#: Linux's limits where ``os.pathconf`` cannot tell: bytes per path component, and per path (with its final NUL).
NAME_MAX, PATH_MAX = 255, 4096
_RESERVED_NAMES = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)), *(f"LPT{i}" for i in range(1, 10))}


def _fs_limit(folder: str | None, key: str, default: int) -> int:
    """``os.pathconf`` of the nearest existing folder at or above ``folder`` (``PC_NAME_MAX``, ``PC_PATH_MAX``),
    else ``default`` (no folder, no ``pathconf`` on this platform, or no limit it can tell)."""
    if folder is None or not hasattr(os, "pathconf"):
        return default
    probe = os.path.abspath(folder)
    while not os.path.isdir(probe) and os.path.dirname(probe) != probe:
        probe = os.path.dirname(probe)
    try:
        value = os.pathconf(probe, key)
    except (OSError, ValueError):
        return default
    return int(value) if value and value > 0 else default


def mtl_safe_name(name: str) -> str:
    """``name`` as an MTL/OBJ file reference reads back the same everywhere: one token (whitespace becomes ``_``;
    readers that split ``map_Kd`` lines at whitespace take ``my mesh -x`` for the option ``-x``) that does not
    start with ``-`` (read as an option)."""
    safe = re.sub(r"\s", "_", name)
    return "_" + safe if safe.startswith("-") else safe


def validate_prefix(filename_prefix: str, output_dir: str | None = None) -> tuple[str, str]:
    """Split a ``filename_prefix`` like ``"GenesisTex/duck"`` into (subfolder, name), refusing anything that could
    leave the output folder (absolute paths, drive letters, ``..``) or is empty, and names a file system cannot
    take: a component longer than it takes, or (under ``output_dir``, or alone when that is not known) paths
    longer than ``PC_PATH_MAX`` (else 4096 bytes), so the export fails here, before any work and before any folder
    is made, not with a raw OSError after the whole pipeline."""
    if not isinstance(filename_prefix, str) or not filename_prefix.strip():
        raise ExportError("filename_prefix is empty; give a name such as 'GenesisTex/mesh'.")
    p = filename_prefix.strip().replace("\\", "/")
    if p.startswith("/") or re.match(r"^[A-Za-z]:", p) or p.startswith("~"):
        raise ExportError(
            f"filename_prefix '{filename_prefix}' is an absolute path; give a path relative to ComfyUI's output "
            "folder such as 'GenesisTex/mesh'."
        )
    parts = [s for s in p.split("/") if s not in ("", ".")]
    if any(s == ".." for s in parts):
        raise ExportError(
            f"filename_prefix '{filename_prefix}' contains '..'; exports stay inside ComfyUI's output folder. "
            "Use a relative path without '..'."
        )
    if not parts:
        raise ExportError(f"filename_prefix '{filename_prefix}' names no file; give a name such as 'mesh'.")
    bad = [s for s in parts if re.search(r'[<>:"|?*\x00-\x1f]', s)]
    if bad:
        raise ExportError(f"filename_prefix '{filename_prefix}' has characters not allowed in file names: {bad[0]!r}")
    folder = None if output_dir is None else os.path.join(os.path.abspath(output_dir), *parts[:-1])
    name_max = _fs_limit(folder, "PC_NAME_MAX", NAME_MAX)
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        limit = min(NAME_BYTES, name_max - len(_LONGEST_SUFFIX) - 1) if last else name_max
        if len(part.encode("utf-8")) > limit:
            raise ExportError(f"filename_prefix: '{part[:40]}...' is {len(part.encode('utf-8'))} bytes long; file "
                              f"systems take {name_max} per name"
                              + (" and the counter and suffix need the rest" if last else "")
                              + f": keep it to {limit} bytes.")
        if part.split(".")[0].upper() in _RESERVED_NAMES or part.endswith((".", " ")):
            raise ExportError(f"filename_prefix: '{part}' is a name Windows cannot use (a reserved device name, "
                              "or a trailing dot or space); choose another.")
    # the longest path an export writes: the sidecar (or the OBJ's MTL/PNG, one byte longer for a leading '-')
    path_max = _fs_limit(folder, "PC_PATH_MAX", PATH_MAX)
    stem = "/".join(parts[:-1] + [mtl_safe_name(parts[-1])])
    longest = os.path.join(os.path.abspath(output_dir), stem) if output_dir is not None else stem
    need = len((longest + _LONGEST_SUFFIX).encode("utf-8")) + 1  # the path's final NUL counts
    if need > path_max:
        prefix_bytes = len("/".join(parts).encode("utf-8"))
        room = prefix_bytes - (need - path_max)
        where = "" if output_dir is None else f" under the output folder {os.path.abspath(output_dir)}"
        raise ExportError(f"filename_prefix is {prefix_bytes} bytes long ({len(parts)} names), which makes paths of "
                          f"{need - 1} bytes{where}; the file system takes at most {path_max - 1} bytes per path: "
                          f"shorten the prefix to at most {max(room, 0)} bytes (fewer or shorter folders).")
    return "/".join(parts[:-1]), parts[-1]


@dataclass(frozen=True)
class ExportResult:
    """Paths of written files, absolute and relative to the output folder (forward slashes)."""

    paths: tuple[str, ...]
    relative: tuple[str, ...]
    subfolder: str
    filenames: tuple[str, ...]


def _inside(root: str, path: str) -> bool:
    root = os.path.realpath(root)
    return os.path.commonpath([root, os.path.realpath(path)]) == root


def _next_counter(folder: str, *names: str) -> int:
    """One more than the highest counter of any file named ``<name>_NNNNN_.*`` for any of ``names``."""
    pats = [re.compile(re.escape(name) + r"_(\d+)_\.") for name in dict.fromkeys(names)]
    best = 0
    for f in os.listdir(folder):
        for pat in pats:
            m = pat.match(f)
            if m:
                best = max(best, int(m.group(1)))
    return best + 1


def _file_mode() -> int:
    """The mode ``open()`` would give a new file under the process umask (0644 for the usual 022)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _claim(folder: str, name: str, payloads: dict[str, bytes],
           stems: dict[str, str] | None = None) -> tuple[int, list[str]]:
    """Write ``payloads`` (extension -> bytes) as ``name_NNNNN_.<ext>`` (``stems[ext]`` instead of ``name`` where
    given) with one counter for all, never replacing an existing file. Each file is written to a temp file first and
    hard-linked to its final name; the files get the umask's mode like any file the host writes (``mkstemp`` alone
    would leave them 0600)."""
    stems = stems or {}
    counter = _next_counter(folder, name, *stems.values())
    mode = _file_mode()
    while True:
        written: list[str] = []
        temps: list[str] = []
        try:
            for data in payloads.values():
                fd, tmp = tempfile.mkstemp(prefix=".gtex-", suffix=".part", dir=folder)
                temps.append(tmp)
                os.fchmod(fd, mode)
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            for (ext, _), tmp in zip(payloads.items(), temps):
                final = os.path.join(folder, f"{stems.get(ext, name)}_{counter:05}_.{ext}")
                os.link(tmp, final)  # fails if the name exists: no overwrite, even under a race
                written.append(final)
            return counter, written
        except FileExistsError:
            for f in written:  # we created these moments ago under the clashing counter
                os.unlink(f)
            counter += 1
        finally:
            for tmp in temps:
                if os.path.exists(tmp):
                    os.unlink(tmp)


def texture_to_png(texture: torch.Tensor) -> bytes:
    """(T, T, 3) float in [0, 1] -> PNG bytes (row 0 of the tensor is the top row of the image, v = 1)."""
    from PIL import Image

    arr = (texture.detach().cpu().float().clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def _material(texture: torch.Tensor, name: str | None = None):
    import trimesh
    from PIL import Image

    arr = (texture.detach().cpu().float().clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    return trimesh.visual.material.PBRMaterial(name=name, baseColorTexture=Image.fromarray(arr, "RGB"),
                                               metallicFactor=0.0, roughnessFactor=1.0, doubleSided=True)


def glb_bytes(mesh: GTexMesh, texture: torch.Tensor, metadata: dict[str, str] | None = None,
              per_object: bool = False) -> bytes:
    """The mesh in its original units with ``texture`` as PBR baseColor, as GLB bytes. ``metadata`` (string values,
    e.g. the JSON of the prompt and the workflow) goes into ``asset.extras``, where core SaveGLB puts it and
    frontends look for a graph to restore. ``per_object``: a scene's objects each get a material and texture of
    their own (:mod:`object_textures`) instead of sharing the atlas; a single object keeps the atlas.

    A mesh read from a glTF (:func:`write_back_applies`) is written back into that file
    (:func:`.gltf_document.write_back`: only the base colour replaced, and after an unwrap the painted
    primitives re-indexed to the new layout), unless ``per_object`` asks for a material and texture per object,
    which needs UVs of their own: that file is rebuilt."""
    import trimesh

    uvs = mesh.require_uvs("export")
    result = None
    if write_back_applies(mesh) and not per_object:
        try:
            result = gltf_document.write_back(mesh.source_document, texture, metadata, _new_layout(mesh))
        except gltf_document.GltfDocumentError as exc:
            if mesh.unpainted_parts:  # a file rebuilt from the mesh would lose them
                raise ExportError(f"{mesh.source}: the texture cannot be written back into the file ({exc}), and a "
                                  f"file rebuilt from the mesh would lose {', '.join(map(repr, mesh.unpainted_parts))} "
                                  "(left out of the painting: UV mode textured_only); unwrap with 'keep_if_valid' to "
                                  "paint every part.") from None
            log.warning("%s: rebuilding the file from the mesh (skins, animations and extensions are not kept): "
                        "%s", mesh.source, exc)
    if result is None and mesh.unpainted_parts:
        raise ExportError(f"{mesh.source}: {', '.join(map(repr, mesh.unpainted_parts))} were left out of the painting "
                          "(UV mode textured_only), and only the GLB written back into your file keeps them; export "
                          "with textures 'atlas', or unwrap with 'keep_if_valid' to paint every part.")
    if result is not None:
        log.info("%s: the painted texture written back into the file (material %s; nodes, skins, animations, "
                 "morph targets and everything else as they were)%s", mesh.source, ", ".join(result.materials),
                 "".join(f"; {n}" for n in result.notes))
        return result.glb
    # trimesh stores UVs v-up (like us) and flips to glTF's v-down when writing.
    if mesh.scene is not None and mesh.scene.num_parts > 1:
        scene = _scene_of_parts(mesh, _object_geometry(mesh, uvs, texture, per_object))
    else:
        only = mesh.materials.names[0] if mesh.materials is not None and len(mesh.materials.names) == 1 else None
        visual = trimesh.visual.TextureVisuals(uv=uvs.numpy().astype(np.float64), material=_material(texture, only))
        # normalisation is a move and a uniform scale: the render-space normals are the user's directions
        scene = trimesh.Scene(trimesh.Trimesh(mesh.original_vertices().numpy(), mesh.faces.numpy(), visual=visual,
                                              vertex_normals=mesh.export_normals.numpy().astype(np.float64),
                                              process=False))
    def add_extras(tree: dict) -> None:
        if metadata:
            tree.setdefault("asset", {})["extras"] = {str(k): str(v) for k, v in metadata.items()}

    # NORMAL always: without it glTF clients must shade flat (Blender imports every face flat, three.js too)
    return typing.cast(bytes, trimesh.exchange.gltf.export_glb(scene, include_normals=True,
                                                               tree_postprocessor=add_extras))


def write_back_applies(mesh: GTexMesh) -> bool:
    """Whether the GLB export writes the texture back into the glTF the mesh was read from (the user's document
    with the painted base colour, instead of a file rebuilt from the mesh): with its UVs unchanged, or with a new
    UV layout whose vertices know their rows in the file (:func:`_new_layout`)."""
    source = mesh.source_document
    if not isinstance(source, gltf_document.GltfSource) or mesh.uvs is None:
        return False
    return source.paints(mesh.uvs) or mesh.vertex_origins is not None


def _new_layout(mesh: GTexMesh) -> gltf_reindex.NewLayout | None:
    """What the document needs to take the mesh's UVs when they are not the file's own (an unwrap), else None."""
    source = mesh.source_document
    if source.paints(mesh.uvs) or mesh.vertex_origins is None or mesh.uvs is None:
        return None
    if mesh.scene is None:
        return gltf_reindex.NewLayout(mesh.vertex_origins.numpy(), mesh.faces.numpy(), mesh.uvs.numpy())
    names = {n.part: n.name for n in mesh.scene.nodes if n.part >= 0}
    return gltf_reindex.NewLayout(mesh.vertex_origins.numpy(), mesh.faces.numpy(), mesh.uvs.numpy(),
                                  mesh.scene.face_part.numpy(), tuple(names.get(k, "") for k in range(len(names))))


def _object_geometry(mesh: GTexMesh, uvs: torch.Tensor, texture: torch.Tensor, per_object: bool):
    """part -> (world vertices (N, 3), faces (M, 3), uvs (N, 2), material, world normals (N, 3)) for every part
    that owns texels."""
    assert mesh.scene is not None
    if per_object:
        names = {n.part: n.geometry or n.name for n in mesh.scene.nodes if n.part >= 0}
        return {part: (o.vertices, o.faces, o.uvs, _material(o.texture, names[part]), o.normals)
                for part, o in gobject_textures.split_textures(mesh, texture).items()}
    material = _material(texture)
    world = mesh.original_vertices().numpy()
    faces_all = mesh.faces.numpy()
    uv_all = uvs.numpy().astype(np.float64)
    normals_all = mesh.export_normals.numpy()
    out = {}
    for part in sorted(set(mesh.instance_of.values())):
        faces = faces_all[mesh.part_faces[part].numpy()]
        if len(faces):  # every face of a part can have been dropped as degenerate: its node stays, empty
            used, remapped = np.unique(faces, return_inverse=True)
            out[part] = (world[used], remapped.reshape(-1, 3), uv_all[used], material, normals_all[used])
    return out


def _scene_of_parts(mesh: GTexMesh, geometry: dict):
    """The source's scene rebuilt: every node with its name, parent and transform; each part's faces as the
    geometry of its node, in the node's own frame (so world positions and units are the source's). An instance
    that shares an earlier instance's texels places that instance's geometry again (instancing kept); one that
    got texels of its own (after an unwrap) becomes a geometry of its own (made unique)."""
    import trimesh

    layout = mesh.scene
    assert layout is not None
    scene = trimesh.Scene()
    used_names: set[str] = set()
    placed: dict[int, str] = {}
    for node in layout.nodes:
        local = np.asarray(node.local, dtype=np.float64).reshape(4, 4)
        parent = node.parent or scene.graph.base_frame
        owner = mesh.instance_of.get(node.part, node.part)
        if node.part >= 0 and owner in placed:  # an instance sharing an earlier instance's texels: its mesh again
            scene.graph.update(frame_from=parent, frame_to=node.name, matrix=local, geometry=placed[owner])
            continue
        if node.part not in geometry:  # an empty node, or a part whose faces were all dropped as degenerate
            scene.graph.update(frame_from=parent, frame_to=node.name, matrix=local)
            continue
        points_world, faces, uv, material, normals_world = geometry[node.part]
        world = np.asarray(node.world, dtype=np.float64).reshape(4, 4)
        points = np.c_[points_world, np.ones(len(points_world))] @ np.linalg.inv(world).T
        visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
        shape = trimesh.Trimesh(points[:, :3], faces, visual=visual, process=False,
                                vertex_normals=_node_frame_normals(normals_world, world))
        name = node.geometry or node.name
        k = 1
        while name in used_names:  # an instance made unique: its own copy of the geometry
            name, k = f"{node.geometry or node.name}.{k}", k + 1
        used_names.add(name)
        placed[node.part] = name
        scene.add_geometry(shape, node_name=node.name, geom_name=name, parent_node_name=parent, transform=local)
    return scene


def _node_frame_normals(normals_world: np.ndarray, world: np.ndarray) -> np.ndarray:
    """World normals in a node's own frame (its points are ``inv(world) @ p``): the inverse transpose of
    ``inv(world)``'s linear part is ``world``'s transpose; unit length again (a scaled node)."""
    local = np.asarray(normals_world, dtype=np.float64) @ world[:3, :3]
    length = np.linalg.norm(local, axis=1, keepdims=True)
    return np.where(length > 1e-12, local / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))


def read_glb_metadata(path: str) -> dict:
    """``asset.extras`` of a GLB file ({} when it has none); raises :class:`ExportError` for a file that is not GLB."""
    with open(path, "rb") as fh:
        head = fh.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            raise ExportError(f"{path} is not a GLB file")
        length = int.from_bytes(head[12:16], "little")
        if head[16:20] != b"JSON":
            raise ExportError(f"{path}: the first GLB chunk is not JSON")
        tree = json.loads(fh.read(length))
    extras = tree.get("asset", {}).get("extras")
    return extras if isinstance(extras, dict) else {}


def obj_payloads(mesh: GTexMesh, texture: torch.Tensor, base: str) -> dict[str, bytes]:
    """OBJ + MTL + PNG payloads referencing each other by ``base`` (the final file stem) as
    :func:`mtl_safe_name` writes it: store the MTL and the PNG as ``mtl_safe_name(base)`` + ``.mtl`` / ``.png``.

    The file's objects come back under their names (``o``) and its materials under theirs (``usemtl``, one
    ``newmtl`` each in the MTL, every one with ``map_Kd`` the painted texture: they share its one layout)."""
    base = mtl_safe_name(base)
    uv = mesh.require_uvs("export").numpy()
    v = mesh.original_vertices().numpy()
    f = mesh.faces.numpy() + 1
    names, face_material = _obj_material_names(mesh)
    # mtllib first: trimesh takes the first "mtllib" anywhere in the text (a source named so in the comment too)
    lines = [f"mtllib {base}.mtl", f"# GenesisTex export of {' '.join(str(mesh.source).split())}"]
    lines += [f"v {x:.8g} {y:.8g} {z:.8g}" for x, y, z in v]
    lines += [f"vt {a:.8g} {b:.8g}" for a, b in uv]
    lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in mesh.export_normals.numpy()]

    def faces(rows: np.ndarray) -> None:
        current = None
        for k in rows:
            if face_material[k] != current:
                current = face_material[k]
                lines.append(f"usemtl {names[current]}")
            a, b, c = f[k]
            lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")

    if mesh.scene is not None and mesh.scene.num_parts > 1:  # each object under its own name ("o")
        for node in mesh.scene.nodes:
            if node.part >= 0:
                lines.append("o " + " ".join(node.name.split()))  # one line, whatever the name holds
                faces(mesh.part_faces[node.part].numpy())
    else:
        faces(np.arange(len(f)))
    mtl = "".join(f"newmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {base}.png\n" for name in names)
    return {"obj": ("\n".join(lines) + "\n").encode(), "mtl": mtl.encode(), "png": texture_to_png(texture)}


def _obj_material_names(mesh: GTexMesh) -> tuple[list[str], np.ndarray]:
    """The OBJ material names (one token each, as :func:`mtl_safe_name` makes them; names equal after that are
    one material) and the (F,) index of each face's; one material "genesistex" for a mesh without names."""
    if mesh.materials is None:
        return ["genesistex"], np.zeros(mesh.num_faces, dtype=np.int64)
    safe = [mtl_safe_name(n) or "material" for n in mesh.materials.names]
    order = list(dict.fromkeys(safe))
    remap = np.array([order.index(n) for n in safe], dtype=np.int64)
    return order, remap[mesh.materials.face_material.numpy()]


def export_mesh(mesh: GTexMesh, texture: torch.Tensor, output_dir: str, filename_prefix: str,
                formats: tuple[str, ...] = ("glb",), sidecar: dict | None = None,
                metadata: dict[str, str] | None = None, per_object: bool = False) -> ExportResult:
    """Write the textured mesh under ``output_dir`` as ``<prefix>_NNNNN_.glb`` (+ .obj/.mtl/.png).

    Args:
        texture: (T, T, 3) or (1, T, T, 3) in [0, 1].
        formats: any of "glb", "obj".
        sidecar: :func:`sidecar_data` to write beside the GLB as ``<prefix>_NNNNN_.genesistex.json`` (needs "glb").
        metadata: string values for the GLB's ``asset.extras`` (provenance: prompt, workflow).
        per_object: the GLB gives each object of a scene its own material and texture (the OBJ keeps the atlas).

    The paths are listed in the order GLB, OBJ, MTL, PNG, sidecar (those written).
    """
    if texture.ndim == 4:
        if texture.shape[0] != 1:
            raise ExportError(f"texture batch must hold one texture, got {texture.shape[0]}")
        texture = texture[0]
    if texture.ndim != 3 or texture.shape[-1] < 3:
        raise ExportError(f"texture must have shape (1, T, T, 3), got {tuple(texture.shape)}")
    texture = texture[..., :3]
    for fmt in formats:
        if fmt not in ("glb", "obj"):
            raise ExportError(f"unknown export format '{fmt}' (use 'glb' and/or 'obj')")
    if sidecar is not None and "glb" not in formats:
        raise ExportError("the export sidecar describes a GLB; add 'glb' to the formats")
    subfolder, name = validate_prefix(filename_prefix, output_dir)
    output_dir = os.path.abspath(output_dir)
    folder = os.path.join(output_dir, subfolder)
    if not _inside(output_dir, folder):
        raise ExportError(f"filename_prefix '{filename_prefix}' resolves outside the output folder {output_dir}.")
    os.makedirs(folder, exist_ok=True)
    if not _inside(output_dir, folder):  # a symlinked subfolder pointing elsewhere
        raise ExportError(f"'{subfolder}' links outside the output folder {output_dir}; choose another prefix.")
    if mesh.unpainted_parts and ("obj" in formats or per_object):
        raise ExportError(
            f"{mesh.source}: {', '.join(map(repr, mesh.unpainted_parts))} were left out of the painting (UV mode "
            "textured_only), and only the GLB written back into your file keeps them; export the GLB alone with "
            "textures 'atlas', or unwrap with 'keep_if_valid' to paint every part.")
    payloads: dict[str, bytes] = {}
    if "glb" in formats:
        payloads["glb"] = glb_bytes(mesh, texture, metadata, per_object)
    if "obj" in formats:
        # The OBJ refers to its MTL/PNG by name, so the counter must be known first: claim, then rewrite. Those
        # two are stored under the name the OBJ and MTL can spell (one token, no leading '-').
        stems = {"mtl": mtl_safe_name(name), "png": mtl_safe_name(name)}
        counter = _next_counter(folder, name, *stems.values())
        payloads.update(obj_payloads(mesh, texture, f"{name}_{counter:05}_"))
        if sidecar is not None:
            payloads[SIDECAR_EXT] = _sidecar_bytes(sidecar)
        claimed, paths = _claim(folder, name, payloads, stems)
        if claimed != counter:  # lost a race: rewrite the cross references for the counter we got
            for p in paths:
                os.unlink(p)
            return export_mesh(mesh, texture, output_dir, filename_prefix, formats, sidecar, metadata, per_object)
    else:
        if sidecar is not None:
            payloads[SIDECAR_EXT] = _sidecar_bytes(sidecar)
        _, paths = _claim(folder, name, payloads)
    rel = tuple(os.path.relpath(p, output_dir).replace(os.sep, "/") for p in paths)
    return ExportResult(tuple(paths), rel, subfolder, tuple(os.path.basename(p) for p in paths))


# ----------------------------------------------------------------------------------------------------------------
# The sidecar


@dataclass(frozen=True)
class ExportSidecar:
    """What an export recorded beside its GLB.

    Attributes:
        texture_size: (height, width) of the exported texture.
        painting_cameras: (stage, camera set) of the painting stages, sampling first; empty when the exporter did
            not know them.
    """

    texture_size: tuple[int, int]
    painting_cameras: tuple[tuple[str, CameraSet], ...]


def _camera_record(stage: str, cameras: CameraSet) -> dict:
    settings = cameras.settings or cameras.with_views(cameras.views).settings
    assert settings is not None  # with_views always records the settings it used
    return {"stage": str(stage), "name": cameras.name, "width": cameras.width, "height": cameras.height,
            "views": [[float(e), float(a)] for e, a in cameras.views], "projection": settings.projection,
            "fov": settings.fov, "distance": settings.distance, "ortho_half_height": settings.ortho_half_height}


def sidecar_data(texture_size: tuple[int, int], painting_cameras=()) -> dict:
    """The sidecar of an export (JSON-ready): the (height, width) texture size and the (stage, camera set) pairs
    of the painting stages, sampling first."""
    return {"format": SIDECAR_FORMAT, "version": SIDECAR_VERSION,
            "texture_size": [int(texture_size[0]), int(texture_size[1])],
            "painting_cameras": [_camera_record(stage, cams) for stage, cams in painting_cameras]}


def _sidecar_bytes(data: dict) -> bytes:
    return (json.dumps(data, indent=1) + "\n").encode()


def sidecar_path(glb_path) -> Path:
    """``<dir>/<stem>.genesistex.json`` beside ``<dir>/<stem>.glb``."""
    glb = Path(glb_path)
    return glb.with_name(f"{glb.stem}.{SIDECAR_EXT}")


def read_sidecar(glb_path) -> ExportSidecar | None:
    """The sidecar written beside ``glb_path``, or None when there is none (GLBs from older exports or other
    tools). A sidecar that exists but cannot be read raises :class:`ExportError`."""
    path = sidecar_path(glb_path)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != SIDECAR_FORMAT or int(data.get("version", 0)) > SIDECAR_VERSION:
            raise ValueError(f"format {data.get('format')!r} version {data.get('version')!r}")
        cams = tuple((str(r["stage"]), make_camera_set([tuple(v) for v in r["views"]], int(r["width"]),
                                                       int(r["height"]), r["projection"], float(r["fov"]),
                                                       float(r["distance"]), float(r["ortho_half_height"]),
                                                       r["name"]))
                     for r in data.get("painting_cameras", []))
        h, w = data["texture_size"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ExportError(f"{path} is not a GenesisTex export sidecar this version reads ({exc}); delete it to "
                          "measure the GLB without it") from None
    return ExportSidecar((int(h), int(w)), cams)
