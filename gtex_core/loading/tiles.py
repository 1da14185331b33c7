"""One texture per material kept: each material's own UV space laid as a tile of one working atlas.

A character's body, head and clothes, or any multi-material download, give each material an image of its own,
each laid out in the whole UV square. Texture-space sampling paints one texture, so :func:`tiled_uv_space` packs
the materials' UV squares side by side into one atlas (each tile sized by its image's pixels, so texel density
is what the file had; a gap between tiles keeps the bake's gutters from bleeding into a neighbour) and maps each
part's UVs into its tile. The file's UVs themselves are not changed: the export writes each material's image back
at its own size, cut from its tile (:mod:`..uv.material_tiles`), into the material that had it.
:func:`partial_uv_space` keeps the UVs of a file where only some parts have them (tiled as above where those use
several images); the UV step then charts the others into the layout's free space.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass

import numpy as np

from ..geometry import MaterialTile
from .textures import MAX_TEXTURE_SIDE, _same_image, material_image, part_colour, visual_uvs

#: Gap between tiles as a share of the atlas side (at least :data:`MIN_GAP` image pixels): 20 texels of a 1024
#: texture, more than the bake's gutters reach.
GAP = 0.02
MIN_GAP = 4
#: Side of the tile of a material without an image (its parts show the material's colour until painted).
UNTEXTURED_SIDE = 512
#: How far UVs may leave [0, 1] (float noise at the square's edges) and still lie in their tile (clamped).
UV_SLACK = 1e-4


@dataclass(frozen=True)
class Tiled:
    """The parts' UVs mapped into one atlas and what the atlas holds.

    Attributes:
        uvs: (sum V_p, 2) float64 v-up UVs in the atlas.
        image: the PIL RGB atlas of the materials' images (each resized into its tile; the colour of a
            material without an image fills its tile).
        tiles: one :class:`~..geometry.MaterialTile` per UV space.
    """

    uvs: np.ndarray
    image: object
    tiles: tuple[MaterialTile, ...]


def tiled_uv_space(meshes, part_materials: list[int] | None = None) -> tuple[Tiled | None, str]:
    """The parts' UVs as tiles of one atlas, when every part has UVs inside [0, 1] and they use several images.

    Args:
        meshes: the parts (trimesh meshes or :class:`~.scene.Placed`), each with a texture visual.
        part_materials: the glTF material index of each part (-1 for none), or None (no glTF: an OBJ).
    Returns:
        (the tiling, "") or (None, why the parts cannot be tiled).
    """
    groups: list[tuple[typing.Any, object, list[int]]] = []  # (image or None, material when no image, parts)
    for k, m in enumerate(meshes):
        uv = visual_uvs(m.visual)
        if uv is None or len(uv) != len(m.vertices):
            return None, "some objects have no UVs"
        uv = np.asarray(uv, dtype=np.float64)
        if len(uv) and (uv.min() < -UV_SLACK or uv.max() > 1 + UV_SLACK or not np.isfinite(uv).all()):
            return None, (f"the objects use different textures, and material {_name(m.visual, k)!r} has UVs outside "
                          "[0, 1] (its texture repeats), so they cannot be laid side by side")
        image = material_image(m.visual)
        material = getattr(m.visual, "material", None)
        for group in groups:
            if (image is None and group[0] is None and group[1] is material) or (
                    image is not None and group[0] is not None and _same_image(group[0], image)):
                group[2].append(k)
                break
        else:
            groups.append((image, material, [k]))
    if len(groups) < 2:
        return None, "the objects share one UV space"
    sizes: list[tuple[int, int]] = [
        (int(img.size[0]), int(img.size[1])) if img is not None else (UNTEXTURED_SIDE, UNTEXTURED_SIDE)
        for img, _, _ in groups]
    rects, side = pack_tiles(sizes)
    tiles = []
    uvs = [np.zeros((0, 2))] * len(meshes)
    for (_, _, parts), rect, size in zip(groups, rects, sizes):
        names = {part_materials[k] for k in parts} if part_materials is not None else set()
        tiles.append(MaterialTile(rect, size, tuple(sorted(names)), _name(meshes[parts[0]].visual, parts[0])))
        for k in parts:
            local = np.clip(np.asarray(visual_uvs(meshes[k].visual), dtype=np.float64), 0.0, 1.0)
            uvs[k] = np.c_[rect[0] + local[:, 0] * rect[2], rect[1] + local[:, 1] * rect[3]]
    atlas = _atlas_image(groups, rects, meshes, side)
    return Tiled(np.concatenate(uvs), atlas, tuple(tiles)), ""


def pack_tiles(sizes: list[tuple[int, int]]) -> tuple[list[tuple[float, float, float, float]], int]:
    """Rectangles of ``sizes`` (width, height) in pixels packed into one square with a gap around each.

    Shelf packing, tallest first, into the narrowest square that holds every shelf. Returns each rectangle's
    (u0, v0, du, dv) in the square (v-up: shelves from v = 0 upwards) and the square's side in pixels.
    """
    area = sum(w * h for w, h in sizes)
    width = max(max(w for w, _ in sizes), int(math.sqrt(area)))
    order = sorted(range(len(sizes)), key=lambda k: (-sizes[k][1], -sizes[k][0]))
    while True:
        gap = max(MIN_GAP, math.ceil(GAP * width))
        placed: dict[int, tuple[int, int]] = {}
        x = y = shelf = 0
        for k in order:
            w, h = sizes[k]
            if x and x + w > width:
                x, y, shelf = 0, y + shelf + gap, 0
            placed[k] = (x, y)
            x, shelf = x + w + gap, max(shelf, h)
        if y + shelf <= width:
            break
        width = int(width * 1.05) + 1
    return [(placed[k][0] / width, placed[k][1] / width, sizes[k][0] / width, sizes[k][1] / width)
            for k in range(len(sizes))], width


def _atlas_image(groups, rects, meshes, side: int):
    """The PIL atlas (at most :data:`MAX_TEXTURE_SIDE` per side) of each group's image resized into its tile, or
    its material's colour where it has none; black in the gaps."""
    from PIL import Image

    scale = min(1.0, MAX_TEXTURE_SIDE / side)
    out_side = max(1, round(side * scale))
    atlas = Image.new("RGB", (out_side, out_side))
    for (img, _, parts), (u0, v0, du, dv) in zip(groups, rects):
        left, top = round(u0 * out_side), round((1.0 - v0 - dv) * out_side)
        w, h = max(1, round(du * out_side)), max(1, round(dv * out_side))
        if img is None:
            colour = tuple(int(c * 255 + 0.5) for c in part_colour(meshes[parts[0]].visual))
            atlas.paste(Image.new("RGB", (w, h), colour), (left, top))
        else:
            piece = img.convert("RGB")
            atlas.paste(piece if piece.size == (w, h) else piece.resize((w, h), Image.Resampling.BILINEAR),
                        (left, top))
    return atlas


def _name(visual, k: int) -> str:
    return str(getattr(getattr(visual, "material", None), "name", None) or f"part {k}")


def partial_uv_space(meshes) -> tuple[np.ndarray, object, list[int], np.ndarray] | None:
    """When only some of ``meshes`` have UVs and those share one UV space (one image or none): the
    (sum V_p, 2) UVs with NaN rows for the parts without, their image, the indices of the parts without UVs, and
    the (sum V_p, 3) colour those parts show (:func:`part_colour`; NaN rows for the parts with UVs). Parts with UVs
    that use different images are laid as tiles of one atlas (:func:`tiled_uv_space`; the export then writes
    that atlas, re-indexed). None when no part or every part has UVs, or the parts with UVs cannot be tiled."""
    uvs, images, missing, colours = [], [], [], []
    for k, m in enumerate(meshes):
        uv = visual_uvs(m.visual)
        n = len(m.vertices)
        if uv is None or len(uv) != n:
            missing.append(k)
            uvs.append(np.full((n, 2), np.nan))
            colours.append(np.tile(part_colour(m.visual), (n, 1)))
        else:
            uvs.append(np.asarray(uv, dtype=np.float64))
            images.append(material_image(m.visual))
            colours.append(np.full((n, 3), np.nan))
    if not images or not missing:
        return None
    image = images[0]
    if any(not _same_image(images[0], img) for img in images[1:]):
        # one texture per material among the parts with UVs: their UV squares as tiles of one atlas
        textured = [k for k in range(len(meshes)) if k not in missing]
        tiled, _ = tiled_uv_space([meshes[k] for k in textured])
        if tiled is None:
            return None
        starts = np.cumsum([0] + [len(meshes[k].vertices) for k in textured])
        for j, k in enumerate(textured):
            uvs[k] = tiled.uvs[starts[j]:starts[j + 1]]
        image = tiled.image
    return np.concatenate(uvs), image, missing, np.concatenate(colours)
