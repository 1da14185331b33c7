"""Export a textured mesh in the user's units: choose the route, then write it (GLB, optionally OBJ + MTL + PNG).

The route, top to bottom in :func:`glb_bytes`: the user's glTF written back with the painted base colour
(:func:`write_back_applies`: its UVs kept), or re-indexed to the new layout and then written back (after an
unwrap: :func:`_new_layout`), both through :mod:`..gltf`; otherwise a file rebuilt from the mesh, with its objects,
names, transforms and normals (:mod:`.rebuild`). :func:`export_mesh` writes the result through
:mod:`.files`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass

import numpy as np
import torch

from .. import LOGGER_NAME
from .. import gltf as gltf_document
from ..geometry import GTexMesh
from ..gltf import reindex as gltf_reindex
from ..uv import material_tiles as gmaterial_tiles
from . import rebuild as grebuild
from .files import (
    SIDECAR_EXT,
    ExportError,
    ExportResult,
    _claim,
    _inside,
    _next_counter,
    _sidecar_bytes,
    mtl_safe_name,
    texture_to_png,
    validate_prefix,
)

log = logging.getLogger(LOGGER_NAME)


@dataclass(frozen=True)
class GlbExport:
    """GLB bytes and what the export did with the user's file, in words (Export GLB's report)."""

    glb: bytes
    report: str


def glb_bytes(mesh: GTexMesh, texture: torch.Tensor, metadata: dict[str, str] | None = None,
              per_object: bool = False, allow_loss: bool = False, maps: dict | None = None) -> bytes:
    """The GLB bytes of :func:`glb_export`."""
    return glb_export(mesh, texture, metadata, per_object, allow_loss, maps).glb


def glb_export(mesh: GTexMesh, texture: torch.Tensor, metadata: dict[str, str] | None = None,
               per_object: bool = False, allow_loss: bool = False, maps: dict | None = None) -> GlbExport:
    """The mesh in its original units with ``texture`` as PBR baseColor, as GLB bytes, and the report of what was
    done. ``metadata`` (string values, e.g. the JSON of the prompt and the workflow) goes into ``asset.extras``,
    where core SaveGLB puts it and frontends look for a graph to restore. ``per_object``: a scene's objects each
    get a material and texture of their own (:mod:`object_textures`) instead of sharing the atlas; a single object
    keeps the atlas. ``maps``: the other material maps in the same layout (:data:`..gltf.maps.CHANNELS` ->
    (T, T, 3)), written beside the base colour.

    The route first (:func:`export_route`), then the route: the user's document written back (re-indexed first
    after an unwrap), or, where the document refuses the texture, a file rebuilt from the mesh, which is also the
    route of every other format and of ``per_object``. A rebuild of a glTF drops what trimesh does not write
    (:func:`~..gltf.rebuild_losses`): refused unless ``allow_loss``, else said in the report and the log.

    Raises:
        ExportError: a rebuild would drop parts of the user's glTF and ``allow_loss`` is off (naming them and the
            ways out), or would lose parts left out of the painting.
    """
    uvs = mesh.require_uvs("export")
    maps = {k: v for k, v in (maps or {}).items() if v is not None}
    if unknown := set(maps) - set(gltf_document.maps.CHANNELS):
        raise ExportError(f"unknown material map(s) {sorted(unknown)}; the maps are "
                          f"{', '.join(gltf_document.maps.CHANNELS)}")
    if maps and per_object:
        raise ExportError(f"{mesh.source}: textures 'per_object' lays each object out anew and writes its base colour "
                          "only; export the material maps with textures 'atlas'.")
    why = ""
    if export_route(mesh, per_object) != REBUILD:
        glb, said = _written_back(mesh, texture, metadata, maps)
        if glb is not None:
            return GlbExport(glb, said)
        why = said
    elif mesh.source_document is not None:
        why = ("textures 'per_object' rebuilds the file from the mesh" if per_object else
               "a step replaced the mesh's UVs without keeping track of the file's vertices")
    if mesh.unpainted_parts:
        raise ExportError(f"{mesh.source}: {', '.join(map(repr, mesh.unpainted_parts))} were left out of the painting "
                          "(UV mode textured_only), and only the GLB written back into your file keeps them; export "
                          "with textures 'atlas', or unwrap with 'keep_if_valid' to paint every part.")
    report = "a GLB built from the mesh: objects, names, transforms, UVs, normals and the painted texture"
    if mesh.source_document is not None:
        lost = gltf_document.rebuild_losses(mesh.source_document.document)
        if lost and not allow_loss:
            way_out = "export with textures 'atlas' to write the texture back into your file; " if per_object else ""
            raise ExportError(f"{mesh.source}: {why}, and that file would drop {', '.join(lost)} of your glTF; "
                              f"nothing was written. {way_out[:1].upper() + way_out[1:]}"
                              f"{'or s' if way_out else 'S'}et keep_rig to 'allow_loss' to write the rebuilt file "
                              "anyway (only the export runs again: the painting is cached).")
        report = (f"rebuilt from the mesh ({why}): " + (f"it drops {', '.join(lost)} of the file" if lost else
                  "the file had no skins, animations, morph targets, cameras, other maps or extensions to drop"))
        log.warning("%s: %s", mesh.source, report)
    return GlbExport(grebuild.rebuilt(mesh, uvs, texture, metadata, per_object, maps), report)


#: The ways an export gives the user's asset back (:func:`export_route`).
WRITE_BACK, REINDEX_THEN_WRITE_BACK, REBUILD = "write back", "re-index, then write back", "rebuild"


def export_route(mesh: GTexMesh, per_object: bool = False) -> str:
    """How the GLB of ``mesh`` is made: :data:`WRITE_BACK` into the glTF it was read from (its UVs kept),
    :data:`REINDEX_THEN_WRITE_BACK` (a new layout whose vertices know their rows in the file), or
    :data:`REBUILD` from the mesh (other formats, ``per_object``, which needs UVs of each object's own)."""
    if per_object or not write_back_applies(mesh):
        return REBUILD
    return WRITE_BACK if _new_layout(mesh) is None else REINDEX_THEN_WRITE_BACK


def _written_back(mesh: GTexMesh, texture: torch.Tensor, metadata: dict[str, str] | None,
                  maps: dict) -> tuple[bytes | None, str]:
    """(the user's document with the painted base colour (:func:`.gltf.write_back`), what was done), or (None, why
    not) when the document cannot take it and a file rebuilt from the mesh loses nothing the painting kept."""
    layout = _new_layout(mesh)
    tiles = _tile_images(mesh, texture, maps) if layout is None else None
    try:
        result = gltf_document.write_back(mesh.source_document, texture, metadata, layout, tiles,
                                          maps if tiles is None else None)
    except gltf_document.GltfDocumentError as exc:
        if mesh.unpainted_parts:  # a file rebuilt from the mesh would lose them
            raise ExportError(f"{mesh.source}: the texture cannot be written back into the file ({exc}), and a "
                              f"file rebuilt from the mesh would lose {', '.join(map(repr, mesh.unpainted_parts))} "
                              "(left out of the painting: UV mode textured_only); unwrap with 'keep_if_valid' to "
                              "paint every part.") from None
        reason = str(exc)
        prefix = f"{mesh.source_document.name}: "
        return None, f"the texture cannot be written back into the file: {reason.removeprefix(prefix)}"
    report = (("re-indexed to the new UVs and " if layout is not None else "")
              + f"written back into {mesh.source_document.name} (material {', '.join(result.materials)}; nodes, "
              "skins, animations, morph targets and everything else as they were)"
              + "".join(f"; {n}" for n in result.notes) + (_tiles_note(mesh, texture) if tiles is not None else ""))
    log.info("%s: %s", mesh.source, report)
    return result.glb, report


def _tile_images(mesh: GTexMesh, texture: torch.Tensor, maps: dict) -> list[tuple[tuple[int, ...], dict]] | None:
    """(the materials, their base colour and maps) per UV space when the file gave each material a texture of its
    own and the mesh still has its UVs, else None (one texture for every painted material)."""
    tiles = mesh.material_tiles
    if not tiles or any(not t.materials for t in tiles):
        return None
    cut = {"base_colour": gmaterial_tiles.tile_images(texture, tiles)}
    for channel, image in maps.items():
        cut[channel] = gmaterial_tiles.tile_images(image, tiles)
    return [(t.materials, {channel: images[k] for channel, images in cut.items()}) for k, t in enumerate(tiles)]


def _tiles_note(mesh: GTexMesh, texture: torch.Tensor) -> str:
    """Each material's image size and the painted texels it was made from (upsampled where fewer)."""
    side = int(texture.shape[0])
    parts = []
    for t in mesh.material_tiles:
        painted = (round(t.rect[2] * side), round(t.rect[3] * side))
        parts.append(f"{t.name!r} {t.size[0]}x{t.size[1]} from {painted[0]}x{painted[1]} painted texels")
    fewer = any(round(t.rect[2] * side) < t.size[0] for t in mesh.material_tiles)
    return ("; each material's image at its own size (" + ", ".join(parts) + ")"
            + ("; raise texture_size for the full detail of the larger ones" if fewer else ""))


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


#: The material maps an MTL can name (the PBR extension Blender and three.js read): the payload's extension (the
#: image beside the base colour's), the MTL statement and what of the map it holds.
OBJ_MAPS = {"roughness.png": ("map_Pr", "metallic_roughness", 1), "metallic.png": ("map_Pm", "metallic_roughness", 2),
            "normal.png": ("norm", "normal", None), "emissive.png": ("map_Ke", "emissive", None)}


def obj_payloads(mesh: GTexMesh, texture: torch.Tensor, base: str, maps: dict | None = None) -> dict[str, bytes]:
    """OBJ + MTL + PNG payloads referencing each other by ``base`` (the final file stem) as
    :func:`mtl_safe_name` writes it: store the MTL and the PNGs as ``mtl_safe_name(base)`` + ``.mtl`` / ``.png``
    (and each map's extension of :data:`OBJ_MAPS`).

    The file's objects come back under their names (``o``) and its materials under theirs (``usemtl``, one
    ``newmtl`` each in the MTL, every one with ``map_Kd`` the painted texture: they share its one layout). Given
    ``maps`` (:func:`glb_export`'s), each material also names the roughness, metallic, normal and emissive images
    (``map_Pr``, ``map_Pm``, ``norm``, ``map_Ke``; roughness and metallic as grey images of their channel; the
    normal map also as ``map_Bump``, the statement Blender reads it from)."""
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
    given = {k: v for k, v in (maps or {}).items() if v is not None}
    images = {ext: (stmt, given[key] if channel is None else given[key][..., channel:channel + 1].expand(-1, -1, 3))
              for ext, (stmt, key, channel) in OBJ_MAPS.items() if key in given}
    pbr = "".join(f"{stmt} {base}.{ext}\n" for ext, (stmt, _) in images.items())
    # Blender's OBJ importer (5.0) skips "norm" and reads map_Bump as its normal map, as its exporter writes it
    pbr += f"map_Bump -bm 1 {base}.normal.png\n" if "normal.png" in images else ""
    pbr += "Ke 1 1 1\n" if "emissive.png" in images else ""  # MTL readers multiply the map by Ke, as glTF does
    mtl = "".join(f"newmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {base}.png\n{pbr}" for name in names)
    return {"obj": ("\n".join(lines) + "\n").encode(), "mtl": mtl.encode(), "png": texture_to_png(texture),
            **{ext: texture_to_png(image) for ext, (_, image) in images.items()}}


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
                metadata: dict[str, str] | None = None, per_object: bool = False,
                allow_loss: bool = False, maps: dict | None = None) -> ExportResult:
    """Write the textured mesh under ``output_dir`` as ``<prefix>_NNNNN_.glb`` (+ .obj/.mtl/.png).

    Args:
        texture: (T, T, 3) or (1, T, T, 3) in [0, 1].
        formats: any of "glb", "obj".
        sidecar: :func:`sidecar_data` to write beside the GLB as ``<prefix>_NNNNN_.genesistex.json`` (needs "glb").
        metadata: string values for the GLB's ``asset.extras`` (provenance: prompt, workflow).
        per_object: the GLB gives each object of a scene its own material and texture (the OBJ keeps the atlas).
        allow_loss: a GLB rebuilt from the mesh may drop parts of the user's glTF (skins, animations, ...; the
            report says which); without it such an export is refused (:func:`glb_export`).
        maps: the other material maps for the GLB (:data:`..gltf.maps.CHANNELS` -> (T, T, 3)); the OBJ's MTL
            names the base colour only (the report says so).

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
    report = ""
    if "glb" in formats:
        made = glb_export(mesh, texture, metadata, per_object, allow_loss, maps)
        payloads["glb"], report = made.glb, made.report
        given = [k for k, v in (maps or {}).items() if v is not None]
        if given:
            report += f"; material maps written: {', '.join(given)}"
            if "obj" in formats:
                named = [stmt for stmt, key, _ in OBJ_MAPS.values() if key in given]
                named += ["map_Bump (as Blender reads a normal map)"] if "normal" in given else []
                report += f" (the OBJ's MTL names them with {', '.join(named)})" if named else ""
                if "occlusion" in given:
                    report += "; occlusion has no MTL statement: in the GLB only"
    if "obj" in formats:
        # The OBJ refers to its MTL/PNG by name, so the counter must be known first: claim, then rewrite. Those
        # two are stored under the name the OBJ and MTL can spell (one token, no leading '-').
        exts = ["mtl", "png"] + [ext for ext, (_, key, _) in OBJ_MAPS.items() if (maps or {}).get(key) is not None]
        stems = {ext: mtl_safe_name(name) for ext in exts}
        counter = _next_counter(folder, name, *stems.values())
        payloads.update(obj_payloads(mesh, texture, f"{name}_{counter:05}_", maps))
        if sidecar is not None:
            payloads[SIDECAR_EXT] = _sidecar_bytes(sidecar)
        claimed, paths = _claim(folder, name, payloads, stems)
        if claimed != counter:  # lost a race: rewrite the cross references for the counter we got
            for p in paths:
                os.unlink(p)
            return export_mesh(mesh, texture, output_dir, filename_prefix, formats, sidecar, metadata, per_object,
                               allow_loss, maps)
    else:
        if sidecar is not None:
            payloads[SIDECAR_EXT] = _sidecar_bytes(sidecar)
        _, paths = _claim(folder, name, payloads)
    rel = tuple(os.path.relpath(p, output_dir).replace(os.sep, "/") for p in paths)
    return ExportResult(tuple(paths), rel, subfolder, tuple(os.path.basename(p) for p in paths), report)
