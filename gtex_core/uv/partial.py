"""Partial UV layouts: a file whose textured parts have UVs of their own beside material-only parts without
(glass, trim; :class:`~.mesh.PartialUVs`) keeps its layout.

:func:`complete_partial_uvs` unwraps only the parts without UVs and packs their charts into the largest free square
of the file's layout (:func:`largest_free_square` on a grid of its texels, the charts' gutter kept), so the textured
parts keep their texels and the export writes only the charted parts anew (:mod:`.gltf_reindex` leaves a
primitive that kept its UVs as it is). :func:`textured_parts_only` paints only the parts that have UVs. The UV
policy (:func:`.uv.ensure_uvs`) calls both.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import torch
import torch.nn.functional as F

from .. import LOGGER_NAME
from ..geometry import GTexMesh, MaterialNames, SceneLayout
from ..render import rasterize_uv
from ..render.raster import coverage_count, interpolate
from ..support.grid import uv_to_pixels
from .layout import MAX_XATLAS_FACES, UnwrapOptions, UVError, check_existing_uvs, fill_gutters, generate_atlas

log = logging.getLogger(LOGGER_NAME)

#: Grid on which the free space of a partial layout is found (cells per side).
FREE_SPACE_GRID = 256
#: Smallest free square (its side, as a share of the texture's) the parts without UVs are charted into; below it
#: their texels would be too few to paint, and the whole mesh is unwrapped anew instead.
MIN_FREE_SIDE = 1 / 16


class PartialLayoutError(UVError):
    """A partial layout that cannot be kept (its own charts are not valid for baking, or it has no free space
    for the other parts); the UV step then unwraps the whole mesh."""


def complete_partial_uvs(mesh: GTexMesh, options: UnwrapOptions = UnwrapOptions()) -> tuple[GTexMesh, str]:
    """The mesh with the file's UVs kept where it has them and xatlas charts for the other parts, packed into
    the largest free square of the file's layout (see the module docstring); the file's texture kept with them.

    The faces keep their order (scene parts stay as they are); the vertices of the kept parts keep their UVs, the
    others are split at their new chart seams. Returns the mesh and a one-line report.

    Raises:
        PartialLayoutError: the kept charts are not valid for baking, leave no free square of
            :data:`MIN_FREE_SIDE`, or xatlas cannot pack the others into it.
    """
    partial = mesh.partial_uvs
    if partial is None:
        raise UVError(f"{mesh.source}: the mesh has no partial UVs to complete")
    options.validate()
    given = torch.isfinite(partial.uvs).all(dim=1)
    face_kept = given[mesh.faces].all(dim=1)
    charted = (~face_kept).nonzero().squeeze(1)
    if mesh.num_faces - int(face_kept.sum()) > MAX_XATLAS_FACES:
        raise PartialLayoutError(f"the parts without UVs have more than {MAX_XATLAS_FACES} faces")
    kept_uvs = torch.where(given[:, None], partial.uvs, torch.zeros_like(partial.uvs))
    # faces without UVs lie on (0, 0) here: zero area, they cover no texel of the check
    laid = mesh.replace(uvs=kept_uvs, partial_uvs=None)
    check = check_existing_uvs(laid)
    if not check.valid:
        raise PartialLayoutError(f"the file's own UVs are not valid for baking ({check.reason})")
    if charted.numel() == 0:  # the faces without UVs were all dropped (degenerate): nothing to chart
        return laid.replace(texture=partial.texture), f"kept the file's own UVs ({mesh.source})"
    grid = FREE_SPACE_GRID
    owners = laid.texel_faces
    occupied = _occupied_cells(kept_uvs, mesh.faces[owners[face_kept[owners]]], grid)
    gap = int(math.ceil(options.padding * grid / options.texture_size)) + 1
    row, col, side = largest_free_square(_grown(occupied, gap))
    if side < MIN_FREE_SIDE * grid:
        raise PartialLayoutError(
            f"the file's UV layout has no free square of at least 1/{round(1 / MIN_FREE_SIDE)} of the texture for "
            f"the {len(partial.missing)} part(s) without UVs")
    used, local = torch.unique(mesh.faces[charted], return_inverse=True)
    resolution = max(16, int(side / grid * options.texture_size))
    atlas = generate_atlas(mesh.vertices[used], local, resolution, int(options.padding), options)
    if atlas.atlas_count != 1:
        raise PartialLayoutError(f"xatlas could not pack the parts without UVs into the free {side}/{grid} square")
    vmapping, indices, chart_uvs = atlas[0]
    # xatlas's UVs span its atlas (width x height texels): keep their aspect inside the free square
    extent = np.array([atlas.width, atlas.height], dtype=np.float64) / max(atlas.width, atlas.height)
    placed = chart_uvs.astype(np.float64) * extent * (side / grid)
    placed[:, 0] += col / grid
    placed[:, 1] += 1.0 - (row + side) / grid
    keep = torch.unique(mesh.faces[face_kept])
    new_index = torch.full((mesh.num_vertices,), -1, dtype=torch.int64)
    new_index[keep] = torch.arange(len(keep))
    faces = torch.empty_like(mesh.faces)
    faces[face_kept] = new_index[mesh.faces[face_kept]]
    faces[charted] = torch.from_numpy(indices.astype("int64")) + len(keep)
    rows = torch.cat([keep, used[torch.from_numpy(vmapping.astype("int64"))]])
    uvs = torch.cat([partial.uvs[keep], torch.from_numpy(placed).float()])
    share = (side / grid) ** 2
    texture = partial.texture
    done = mesh.replace(
        vertices=mesh.vertices[rows].contiguous(), faces=faces, uvs=uvs.contiguous(), texture=None,
        normals=None if mesh.normals is None else mesh.normals[rows].contiguous(),
        vertex_origins=None if mesh.vertex_origins is None else mesh.vertex_origins[rows].contiguous(),
        partial_uvs=None, notes=mesh.notes + ("the file's UVs kept; xatlas charts for the parts without",))
    if texture is not None and partial.colours is not None:
        # the file's image holds nothing meant for the new charts: they show their part's own colour, so a workflow
        # that keeps the file's texture outside an edit keeps their look
        texture = _charts_in_their_colour(done, texture, charted, partial.colours[rows], (row, col, side, grid))
    done = done.replace(texture=texture)
    density = _texel_density(done, charted) / max(_texel_density(done, face_kept.nonzero().squeeze(1)), 1e-30)
    names = ", ".join(repr(n) for n in partial.missing if n) or f"{len(partial.missing)} part(s)"
    report = (f"kept the file's own UVs and charted the parts without UVs ({names}) into its free space "
              f"({share:.0%} of the texture, {math.sqrt(density):.2g}x the texel density of the textured parts)")
    log.info("%s: %s", mesh.source, report)
    return done, report


def textured_parts_only(mesh: GTexMesh) -> tuple[GTexMesh, str]:
    """The mesh with its own UVs, painting only the parts that have them: the faces of the parts without UVs
    (material-only parts such as glass or trim) are left out of the painting, and the export, which writes back
    into the user's glTF, leaves those parts as the file has them. A mesh whose parts all have UVs is kept as
    it is.

    Raises:
        UVError: the mesh has no UVs at all, its UVs are not valid for baking, or it has parts without UVs but
            is not a glTF that the export writes back into (an OBJ's export would lose those parts).
    """
    if mesh.uvs is not None and mesh.partial_uvs is None:
        check = check_existing_uvs(mesh)
        if not check.valid:
            raise UVError(f"{mesh.source}: its UVs cannot be kept ({check.reason}); use mode 'xatlas'")
        return mesh, f"kept the mesh's own UVs ({mesh.source}); every part has them"
    partial = mesh.partial_uvs
    if partial is None:
        raise UVError(f"{mesh.source} has no UVs: no part is textured to paint; use mode 'keep_if_valid' or "
                      "'xatlas'")
    if mesh.source_document is None or mesh.vertex_origins is None:
        why = ("a glTF/GLB file, whose export keeps the other parts as they are (an OBJ export would leave them "
               "out)" if mesh.source_document is None else
               "a glTF whose primitives the loader could match to the mesh (this file's could not be)")
        raise UVError(f"{mesh.source}: painting only the textured parts needs {why}; use 'keep_if_valid'")
    given = torch.isfinite(partial.uvs).all(dim=1)
    face_kept = given[mesh.faces].all(dim=1)
    scene = mesh.scene
    if scene is not None:
        scene = SceneLayout(scene.nodes, scene.face_part[face_kept])
    materials = mesh.materials
    if materials is not None:
        materials = MaterialNames(materials.names, materials.face_material[face_kept])
    done = mesh.replace(
        faces=mesh.faces[face_kept].contiguous(), scene=scene, materials=materials, texture=partial.texture,
        uvs=torch.where(given[:, None], partial.uvs, torch.zeros_like(partial.uvs)).contiguous(),
        partial_uvs=None, notes=mesh.notes + ("painting only the parts with UVs",),
        unpainted_parts=tuple(n or "a part without a name" for n in partial.missing))
    check = check_existing_uvs(done)
    if not check.valid:
        raise UVError(f"{mesh.source}: its UVs cannot be kept ({check.reason}); use mode 'xatlas'")
    names = ", ".join(repr(n) for n in partial.missing if n) or f"{len(partial.missing)} part(s)"
    return done, (f"kept the file's own UVs; painting only the parts that have them: {names} left as the file has "
                  "them")


def _charts_in_their_colour(mesh: GTexMesh, texture: torch.Tensor, charted: torch.Tensor, colours: torch.Tensor,
                            square: tuple[int, int, int, int]) -> torch.Tensor:
    """(H, W, 3) ``texture`` with the texels of the faces ``charted`` in their vertices' ``colours`` (V, 3) and
    the rest of the free ``square`` (row, column, side on a grid of ``grid`` cells) filled from them (the charts'
    gutters: bilinear lookups and mip levels at their edges read the same colour)."""
    h, w = texture.shape[:2]
    frags = rasterize_uv(mesh, w, h, owners=charted)
    inside = frags.face_id >= 0
    painted = torch.where(inside[..., None], interpolate(colours.nan_to_num(1.0), mesh.faces, frags), texture)
    row, col, side, grid = square
    r0, r1 = row * h // grid, -(-(row + side) * h // grid)
    c0, c1 = col * w // grid, -(-(col + side) * w // grid)
    painted[r0:r1, c0:c1] = fill_gutters(painted[r0:r1, c0:c1].contiguous(), inside[r0:r1, c0:c1].contiguous())
    return painted.contiguous()


def _occupied_cells(uvs: torch.Tensor, faces: torch.Tensor, grid: int) -> np.ndarray:
    """(grid, grid) bool: the cells the charts of ``faces`` cover or touch. Cell centres inside a face, and the
    cells of points along every edge at half a cell apart, so an island smaller than a cell, or a sliver between
    centres, still counts (a centre test alone misses them, and the new charts would be packed over them)."""
    occupied = coverage_count(uv_to_pixels(uvs.clamp(0, 1), grid), faces, grid, grid).numpy() > 0
    if faces.numel() == 0:
        return occupied
    corners = uvs.clamp(0, 1).double()[faces]  # (F, 3, 2)
    starts, ends = corners.reshape(-1, 2), corners.roll(-1, dims=1).reshape(-1, 2)
    steps = ((ends - starts).abs().max(dim=1).values * grid * 2).ceil().long().clamp_min(1)
    edge = torch.repeat_interleave(torch.arange(len(steps)), steps + 1)
    offsets = torch.arange(int(edge.numel())) - torch.repeat_interleave(torch.cumsum(steps + 1, 0) - (steps + 1),
                                                                          steps + 1)
    t = (offsets.double() / steps[edge].double())[:, None]
    points = uv_to_pixels(starts[edge] * (1 - t) + ends[edge] * t, grid).floor().long().clamp(0, grid - 1)
    occupied[points[:, 1].numpy(), points[:, 0].numpy()] = True
    return occupied


def _grown(occupied: np.ndarray, cells: int) -> np.ndarray:
    """(R, R) bool ``occupied`` grown by ``cells`` cells in every direction (the gutter kept around charts)."""
    t = torch.from_numpy(occupied.astype(np.float32))[None, None]
    k = 2 * cells + 1
    return (F.max_pool2d(t, k, stride=1, padding=cells)[0, 0] > 0).numpy()


def largest_free_square(occupied: np.ndarray) -> tuple[int, int, int]:
    """(row, column, side) of the largest square of cells of (R, C) bool ``occupied`` that are all False (its top
    left cell; row 0 at the top); side 0 when every cell is occupied. Binary search on the side over the grid's
    summed-area table: a square of side s fits where its window sums to 0."""
    table = np.zeros((occupied.shape[0] + 1, occupied.shape[1] + 1), dtype=np.int64)
    table[1:, 1:] = occupied.astype(np.int64).cumsum(0).cumsum(1)

    def fits(s: int) -> tuple[int, int] | None:
        window = table[s:, s:] - table[:-s, s:] - table[s:, :-s] + table[:-s, :-s]
        free = np.argwhere(window == 0)
        return (int(free[0][0]), int(free[0][1])) if len(free) else None

    lo, hi, best = 1, min(occupied.shape), (0, 0, 0)
    while lo <= hi:
        mid = (lo + hi) // 2
        found = fits(mid)
        if found is None:
            hi = mid - 1
        else:
            best, lo = (found[0], found[1], mid), mid + 1
    return best


def _texel_density(mesh: GTexMesh, faces: torch.Tensor) -> float:
    """UV area per surface area of the faces ``faces`` of ``mesh`` (which has UVs)."""
    assert mesh.uvs is not None
    tri = mesh.faces[faces]
    p = mesh.vertices[tri].double()
    uv = mesh.uvs[tri].double()
    surface = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=1).norm(dim=1).sum()
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    texels = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).abs().sum()
    return float(texels / surface.clamp_min(1e-30))
