"""UV layouts: a mesh's own UVs checked for baking, the xatlas atlas (cached), chart masks and gutter fill.

Existing UVs are valid for baking when they are one UV space (one geometry, or a scene whose objects share one
texture), every UV lies in [0, 1] (no REPEAT tiling) and no two charts overlap (each texel centre is covered by at
most one face; instances of one geometry that share its texels count once). xatlas is single-threaded and slow on big
meshes (~1 s for 12k faces, ~2 min for 300k), so unwraps are cached by a hash of the geometry and options. Which
layout a mesh gets is :mod:`.policy`'s.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .. import LOGGER_NAME
from ..errors import GTexError
from ..geometry import GTexMesh
from ..render.raster import coverage_count
from ..support.grid import uv_to_pixels
from ..support.owned_cache import OwnedCache

log = logging.getLogger(LOGGER_NAME)


# xatlas on more faces than this takes many minutes (about 2 min at 300k here); refuse with a clear message.
MAX_XATLAS_FACES = 1_000_000


# Fraction of covered texels that may be covered twice before charts count as overlapping (edges of
# adjacent faces can both claim a texel centre within float tolerance).
OVERLAP_TOLERANCE = 1e-3


class UVError(GTexError):
    """UVs cannot be produced or used; the message names the input and the fix."""


@dataclass(frozen=True)
class UVCheck:
    """Whether a mesh's own UVs can be baked into, and why not."""

    valid: bool
    reason: str
    overlap_fraction: float = 0.0


def check_existing_uvs(mesh: GTexMesh, resolution: int = 1024) -> UVCheck:
    """Decide whether ``mesh.uvs`` are valid for baking (see module docstring)."""
    if mesh.uvs is None:
        if mesh.partial_uvs is not None:
            return UVCheck(False, f"{len(mesh.partial_uvs.missing)} of its parts have no UVs")
        return UVCheck(False, "the mesh has no UVs")
    if mesh.geometry_count != 1 and mesh.scene is None:
        return UVCheck(False, f"the file holds {mesh.geometry_count} geometries, each with its own UV space")
    uv = mesh.uvs
    lo, hi = uv.min(dim=0).values, uv.max(dim=0).values
    eps = 1e-4
    if bool((lo < -eps).any() or (hi > 1 + eps).any()):
        return UVCheck(
            False,
            f"UVs leave [0, 1] (u in [{lo[0]:.3g}, {hi[0]:.3g}], v in [{lo[1]:.3g}, {hi[1]:.3g}]): the texture "
            "repeats, so one texel would be painted from several places",
        )
    # instances sharing an earlier instance's texels are meant to overlap it: only texel owners are counted
    counts = coverage_count(uv_to_pixels(uv.clamp(0, 1), resolution), mesh.faces[mesh.texel_faces], resolution,
                            resolution)
    covered = int((counts > 0).sum())
    if covered == 0:
        return UVCheck(False, "the UV charts have zero area")
    overlap = float((counts > 1).sum()) / covered
    if overlap > OVERLAP_TOLERANCE:
        return UVCheck(
            False,
            f"UV charts overlap ({overlap:.1%} of covered texels are shared by several faces, e.g. mirrored or "
            "stacked islands)",
            overlap,
        )
    return UVCheck(True, "existing UVs are valid for baking", overlap)


@dataclass(frozen=True)
class UnwrapOptions:
    """xatlas options. ``padding`` is in texels of the final ``texture_size`` texture; ``resolution`` is the
    atlas packing resolution (0 = texture_size)."""

    texture_size: int = 1024
    padding: int = 4
    resolution: int = 0
    brute_force: bool = False
    chart_iterations: int = 1

    def validate(self) -> None:
        if self.texture_size <= 0:
            raise UVError(f"texture_size must be positive, got {self.texture_size}")
        if self.padding < 0:
            raise UVError(f"padding must be >= 0 texels, got {self.padding}")
        if self.resolution < 0:
            raise UVError(f"resolution must be >= 0 (0 = texture size), got {self.resolution}")
        if self.chart_iterations < 1:
            raise UVError(f"chart_iterations must be >= 1, got {self.chart_iterations}")


#: Unwraps by geometry and options, kept while the meshes they were made for live (see owned_cache).
UNWRAP_CACHE = OwnedCache("xatlas unwraps", max_bytes=256 * 2**20)


def generate_atlas(vertices: torch.Tensor, faces: torch.Tensor, resolution: int, padding: int,
                   options: UnwrapOptions):
    """An xatlas ``Atlas`` of (V, 3) ``vertices`` and (F, 3) ``faces`` packed at ``resolution`` with ``padding``
    atlas texels, chart iterations and brute force from ``options``, bilinear-safe."""
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(vertices.numpy(), faces.numpy().astype("uint32"))
    chart = xatlas.ChartOptions()
    chart.max_iterations = int(options.chart_iterations)
    pack = xatlas.PackOptions()
    pack.resolution = int(resolution)
    pack.padding = int(padding)
    pack.bruteForce = bool(options.brute_force)
    pack.bilinear = True
    atlas.generate(chart, pack)
    return atlas


def xatlas_unwrap(mesh: GTexMesh, options: UnwrapOptions = UnwrapOptions()) -> GTexMesh:
    """A copy of ``mesh`` with a fresh xatlas atlas (vertices split at chart seams). Cached by geometry+options."""
    options.validate()
    if mesh.num_faces > MAX_XATLAS_FACES:
        raise UVError(
            f"{mesh.source}: {mesh.num_faces} faces is more than xatlas can unwrap in reasonable time here "
            f"(limit {MAX_XATLAS_FACES}; ~2 min already at 300k). Decimate the mesh or give it UVs in your 3D tool "
            "and use UV unwrap mode 'keep_if_valid'."
        )
    key = (mesh.geometry_hash, options)
    hit = UNWRAP_CACHE.get(key, owner=mesh)
    if hit is None:
        resolution = options.resolution or options.texture_size
        # Padding is given in final texels; xatlas counts atlas texels.
        pad = int(math.ceil(options.padding * resolution / options.texture_size))
        atlas = generate_atlas(mesh.vertices, mesh.faces, int(resolution), pad, options)
        if atlas.atlas_count != 1:
            raise UVError(
                f"{mesh.source}: xatlas packed the charts into {atlas.atlas_count} atlases, but one texture is "
                f"needed; raise resolution (now {resolution}) or lower padding (now {options.padding})."
            )
        vmapping, indices, uvs = atlas[0]
        hit = (torch.from_numpy(vmapping.astype("int64")), torch.from_numpy(indices.astype("int64")),
               torch.from_numpy(uvs.astype("float32")))
        UNWRAP_CACHE.put(key, hit, owner=mesh)
        log.info("%s: xatlas made %d charts on %d faces", mesh.source, atlas.chart_count, mesh.num_faces)
    vmapping, indices, uvs = hit
    return mesh.replace(
        vertices=mesh.vertices[vmapping].contiguous(),
        faces=indices.contiguous(),
        uvs=uvs.clone(),
        normals=None if mesh.normals is None else mesh.normals[vmapping].contiguous(),
        vertex_origins=None if mesh.vertex_origins is None else mesh.vertex_origins[vmapping].contiguous(),
        texture=None,  # a new layout makes the file's texture meaningless
        notes=mesh.notes + ("UVs from xatlas",),
        partial_uvs=None,
    )


def fill_gutters(texture: torch.Tensor, mask: torch.Tensor, dilate: int = 8) -> torch.Tensor:
    """Fill texels outside ``mask`` so bilinear filtering and mip-mapping at chart borders show no seams.

    The first ``dilate`` rings around the charts take the average of their painted neighbours (nearest-colour
    extension); everything further is filled by push-pull (coarse-to-fine averages), so no texel stays black.

    Args:
        texture: (T, T, C).
        mask: (T, T) bool, texels that hold real colour.
    Returns:
        (T, T, C) texture, unchanged on ``mask``.
    """
    if texture.ndim != 3 or mask.shape != texture.shape[:2]:
        raise UVError(f"texture (T, T, C) and mask (T, T) must match, got {tuple(texture.shape)} and "
                         f"{tuple(mask.shape)}")
    if not bool(mask.any()):
        return texture.clone()
    img = texture.permute(2, 0, 1)[None].float()
    m = mask[None, None].float()
    kernel = torch.ones((1, 1, 3, 3), dtype=img.dtype, device=img.device)
    c = img.shape[1]
    for _ in range(int(dilate)):
        if bool(m.all()):
            break
        wsum = F.conv2d(m, kernel, padding=1)
        csum = F.conv2d(img * m, kernel.expand(c, 1, 3, 3), padding=1, groups=c)
        grow = (wsum > 0) & (m == 0)
        img = torch.where(grow, csum / wsum.clamp_min(1e-12), img)
        m = torch.where(grow, torch.ones_like(m), m)
    if not bool(m.all()):
        img = torch.where(m > 0, img, _push_pull(img * m, m))
    out = img[0].permute(1, 2, 0).to(texture.dtype)
    return torch.where(mask[..., None], texture, out)


def _push_pull(img: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """Fill holes of (1, C, H, W) ``img`` (weights ``m``) with coarse-level averages."""
    if min(img.shape[-2:]) <= 1:
        s = img.sum(dim=(-2, -1), keepdim=True) / m.sum(dim=(-2, -1), keepdim=True).clamp_min(1e-12)
        return s.expand_as(img)
    pooled_w = F.avg_pool2d(m, 2, ceil_mode=True)
    pooled = F.avg_pool2d(img, 2, ceil_mode=True) / pooled_w.clamp_min(1e-12)
    coarse = _push_pull(pooled * (pooled_w > 0), (pooled_w > 0).float())
    up = F.interpolate(coarse, size=img.shape[-2:], mode="bilinear", align_corners=False)
    filled = img / m.clamp_min(1e-12)
    return torch.where(m > 0, filled, up)


def chart_mask(mesh: GTexMesh, height: int, width: int) -> torch.Tensor:
    """(H, W) bool: texels whose centre lies inside a UV chart of ``mesh`` (row 0 is v = 1)."""
    from ..render import rasterize_uv

    return rasterize_uv(mesh, width, height).mask
