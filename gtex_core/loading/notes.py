"""What loading a file found and decided (:class:`LoadFacts`), and the notes that say it to the user.

:func:`~.load.load_mesh` gathers the facts while it runs; :func:`load_notes` words them, a warning where
something of the file was lost, info for how its parts were kept.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from ..geometry import MaterialTile
from . import textures as mesh_textures
from .textures import NO_UVS, TextureChange


@dataclass(frozen=True)
class Merge:
    """How several parts (geometries, objects) became one mesh.

    Attributes:
        parts: the scene's objects; 1 for one object in several materials (an OBJ), which keeps no scene.
        geometries: the distinct geometries they place (fewer than ``parts``: instances).
        uvs_kept: whether the file's own UVs are kept (the parts share one UV space).
        texture_kept: whether its one base-colour texture is kept with them.
        why_not: why the UVs are not kept ("" when they are; :data:`NO_UVS` when the file has none).
        without_uvs: the names of the parts without UVs when the others' UVs are kept for the UV step
            (:class:`~.mesh.PartialUVs`), else ().
        tiles: the materials' own UV spaces as tiles of one atlas when each has its own texture (:mod:`.tiles`).
    """

    parts: int
    geometries: int
    uvs_kept: bool
    texture_kept: bool
    why_not: str
    without_uvs: tuple[str, ...] = ()
    tiles: tuple[MaterialTile, ...] = ()


@dataclass
class LoadFacts:
    """What loading one file found and decided, gathered while it runs (fields in the order their notes come)."""

    #: why an OBJ's objects and groups were not split apart (its size), "" when they were or it names none
    split_too_large: str = ""
    #: the OBJ was split, but its parts could not be told apart: it is kept as one object
    split_unmatched: bool = False
    #: files the mesh names outside its folder, not read
    refused: list[str] = field(default_factory=list)
    #: textures downscaled or left out
    textures: list[TextureChange] = field(default_factory=list)
    #: base-colour images the file declares when none of them could be read, else 0
    unread_images: int = 0
    #: faces dropped for their NaN/infinite vertices
    nan_faces: int = 0
    #: what decoding a glTF's compressed or quantized geometry changed, "" when it had none
    decoded: str = ""
    #: why the glTF document is not kept for write-back, "" when it is (or the file is no glTF)
    document_note: str = ""
    #: the glTF document is kept for write-back; how many of its primitives have tangents
    document_kept: bool = False
    tangents: int = 0
    #: how several parts became one mesh (None for a file of one part)
    merge: Merge | None = None


def load_notes(facts: LoadFacts) -> list[tuple[int, str]]:
    """The notes for ``facts`` as (logging level, text): a warning where something of the file was lost, info for
    how its parts were kept."""
    out: list[tuple[int, str]] = []

    def warn(text: str) -> None:
        out.append((logging.WARNING, text))

    if facts.split_too_large:
        warn(f"the OBJ's objects and groups are not kept apart ({facts.split_too_large}); it is kept as one object")
    if facts.split_unmatched:
        warn("the OBJ's objects and groups could not be told apart; it is kept as one object")
    if facts.refused:
        warn(f"did not read {', '.join(map(repr, facts.refused))}: outside the mesh's folder (copy the files "
             "next to the mesh to use them)")
    for t in facts.textures:
        (w, h), reduced = t.size, t.reduced
        if reduced is None:
            warn(f"left out the file's {w}x{h} texture: it could not be read ({t.error})")
        else:
            warn(f"downscaled the file's {w}x{h} texture to {reduced[0]}x{reduced[1]} (GenesisTex reads textures "
                 f"up to {mesh_textures.MAX_TEXTURE_SIDE} per side)")
    if facts.unread_images:
        warn(f"the file's base-colour image ({facts.unread_images} in all) could not be read (damaged, or too "
             "large to decode): the mesh has no texture of its own")
    if facts.nan_faces:
        warn(f"dropped {facts.nan_faces} faces on NaN/infinite vertices")
    if facts.decoded:
        out.append((logging.INFO, facts.decoded))
    if facts.document_note:
        warn(facts.document_note)
    if facts.document_kept:
        out.append((logging.INFO, "Export GLB (textures 'atlas') writes the painted texture back into this file: "
                    "nodes, skins, animations, morph targets and names kept (after an unwrap the painted "
                    "primitives are re-indexed to the new UVs); an export that cannot keep them refuses "
                    "(keep_rig 'strict') or lists what it drops (keep_rig 'allow_loss')"
                    + (f"; an unwrap drops the tangents of {facts.tangents} primitive(s) (they follow the file's "
                       "UVs; viewers compute new ones)" if facts.tangents else "")))
    m = facts.merge
    if m is None:
        return out
    if m.without_uvs:
        named = [n for n in m.without_uvs if n]
        out.append((logging.INFO, f"{len(m.without_uvs)} part(s) of the file have no UVs"
                    + (f" ({', '.join(map(repr, named[:5]))}{', ...' if len(named) > 5 else ''})" if named else "")
                    + ": UV Unwrap ('keep_if_valid') keeps the other parts' own UVs and gives these charts in the "
                    "layout's free space ('xatlas' lays out everything anew)"))
        if m.parts > 1:
            out.append((logging.INFO, f"merged {m.parts} objects ({m.geometries} geometries) of the scene; the "
                        "export gives back the same objects, names and transforms"))
        return out
    if m.tiles:
        out.append((logging.INFO, tiles_note(m.tiles) + (
            f"; the export gives back the same {m.parts} objects, names and transforms" if m.parts > 1 else "")))
        return out
    if m.parts == 1:
        if not m.uvs_kept and m.why_not != NO_UVS:
            out.append((logging.INFO, f"its UVs are not kept ({m.why_not}); unwrap to get one atlas"))
    elif m.uvs_kept:
        out.append((logging.INFO, f"kept the scene's {m.parts} objects ({m.geometries} geometries) in the file's "
                    "own UVs" + (" and its one texture" if m.texture_kept else "") + ", which they share; the "
                    "export gives back the same objects, names and transforms"
                    + (", instances sharing their texels" if m.geometries < m.parts else "")))
    else:
        out.append((logging.INFO, f"merged {m.parts} objects ({m.geometries} geometries) of the scene; their UVs "
                    f"are not kept ({m.why_not}; unwrap to get one atlas); the export gives back the same objects, "
                    "names and transforms"
                    + (", instances made unique (each gets its own texels)" if m.geometries < m.parts else "")))
    return out


def tiles_note(tiles: tuple[MaterialTile, ...]) -> str:
    """The note of a file whose materials each have a texture of their own, kept as tiles of one atlas."""
    named = ", ".join(f"{t.name!r} {t.size[0]}x{t.size[1]}" for t in tiles[:6]) + (", ..." if len(tiles) > 6 else "")
    return (f"kept the file's own UVs of its {len(tiles)} materials, each with its own texture ({named}): they are "
            "painted as tiles of one working atlas, and the glTF export writes each material's image back at its "
            "own size in its own UVs (mode 'xatlas' unwraps everything into one atlas instead)")
