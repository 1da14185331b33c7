"""Inverse rendering R^-1 (view -> texture) in texel space, and the merge of many views into one texture.

R^-1 does not scatter pixels (scattering leaves holes wherever a view is magnified): the UV layout is rasterized
once per (mesh, texture size) into a :class:`TexelGeometry` (each texel's surface point and normal, cached while the
mesh lives), and for each view the texels are projected, tested against the view's depth map and bilinearly sample
the image (:class:`TexelView`). It leaves no holes and decouples the texture size from the view size. Texels that
instances share have one point per instance (:func:`instance_texel_points`); views are merged with weights that
favour the most direct view and fall to 0 edge-on (:func:`softmax_weights`, :func:`bake_views`).
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..geometry import GTexMesh
from ..support import grid as ggrid
from ..support.owned_cache import OwnedCache
from .cameras import CameraSet
from .raster import Fragments, interpolate, rasterize
from .views import RenderError, ViewGeometry, view_geometry, visible_points


@dataclass
class TexelGeometry:
    """The UV layout rasterized at (T, T): each covered texel's surface point and normal.

    Attributes:
        size: T.
        mask: (T, T) bool, texels inside a UV chart.
        position: (T, T, 3) surface point in normalised render space (zero outside charts).
        normal: (T, T, 3) unit surface normal (zero outside charts).
        index: (K,) flat indices of the chart texels; per-view work runs on these only.
        face, bary: (K,) face and (K, 3) barycentrics of each chart texel's point, to interpolate other vertex
            attributes there without rasterizing again (None when not kept).
    """

    size: int
    mask: torch.Tensor
    position: torch.Tensor
    normal: torch.Tensor
    index: torch.Tensor
    face: torch.Tensor | None = None
    bary: torch.Tensor | None = None

    def to(self, device) -> TexelGeometry:
        """The same layout on ``device`` (the cache keeps the CPU copy)."""
        return TexelGeometry(self.size, self.mask.to(device), self.position.to(device), self.normal.to(device),
                             self.index.to(device), None if self.face is None else self.face.to(device),
                             None if self.bary is None else self.bary.to(device))


def rasterize_uv(mesh: GTexMesh, width: int, height: int | None = None,
                 owners: torch.Tensor | None = None) -> Fragments:
    """Rasterize the UV layout of ``mesh`` into a ``width`` x ``height`` texture (row 0 is v = 1): the fragments
    say which face (and where in it) each texel centre lies in. ``owners``: the faces rasterized (default
    ``mesh.texel_faces``: instances sharing texels leave them to one instance, one point per texel)."""
    uvs = mesh.require_uvs("a UV-space raster")
    height = width if height is None else height
    xy = ggrid.uv_to_pixels(uvs, width, height)
    owners = mesh.texel_faces if owners is None else owners
    if owners.numel() == mesh.num_faces:
        return rasterize(xy, torch.ones(xy.shape[0], dtype=torch.float64), mesh.faces, width, height,
                         perspective=False)
    frags = rasterize(xy, torch.ones(xy.shape[0], dtype=torch.float64), mesh.faces[owners], width, height,
                      perspective=False)
    face_id = torch.where(frags.face_id >= 0, owners[frags.face_id.clamp_min(0)], frags.face_id)
    return dataclasses.replace(frags, face_id=face_id)


#: Texel geometries by geometry, UVs and size (~180 MB at 2048²), kept while the meshes they were made for live.
TEXEL_CACHE = OwnedCache("texel geometry", max_bytes=2**30)


def texel_geometry(mesh: GTexMesh, size: int) -> TexelGeometry:
    """Rasterize the UV layout of ``mesh`` at ``size``² (cached by geometry, UVs and size); a texel shared by
    instances holds its owner's point (:attr:`GTexMesh.texel_faces`; :func:`instance_texel_points` the others)."""
    if int(size) != size or size <= 0:
        raise RenderError(f"texture size must be a positive integer, got {size}")
    uvs = mesh.require_uvs("texturing or baking")
    owners = mesh.texel_faces  # which faces own texels depends on the scene too (instances sharing texels)
    key = (mesh.geometry_hash, hashlib.sha256(uvs.numpy().tobytes()).hexdigest(), int(size),
           None if owners.numel() == mesh.num_faces else hashlib.sha256(owners.numpy().tobytes()).hexdigest())
    hit = TEXEL_CACHE.get(key, owner=mesh)
    if hit is not None:
        return hit
    frags = rasterize_uv(mesh, size)
    pos = interpolate(mesh.vertices, mesh.faces, frags)
    n = interpolate(mesh.vertex_normals, mesh.faces, frags)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12) * frags.mask[..., None]
    index = frags.mask.reshape(-1).nonzero().squeeze(1)
    geo = TexelGeometry(int(size), frags.mask, pos, n, index, frags.face_id.reshape(-1)[index],
                        frags.bary.reshape(-1, 3)[index])
    return TEXEL_CACHE.put(key, geo, owner=mesh)


@dataclass
class TexelView:
    """What one view sees in texel space.

    Attributes:
        visible: (T, T) bool, texels seen by the view (depth test with silhouette erosion, facing the camera).
        similarity: (T, T) cosine between texel normal and direction to the camera (0 where not visible).
        xy: (T, T, 2) pixel coordinates of each texel in the view.
        view_size: (H, W) of the view the coordinates refer to.
        visible_index: (K,) flat indices of the visible texels.
        grid: (K, 2) their positions in grid_sample's normalised view coordinates (precomputed: R^-1 runs every
            sampling step with the same geometry).
    """

    visible: torch.Tensor
    similarity: torch.Tensor
    xy: torch.Tensor
    view_size: tuple[int, int]
    visible_index: torch.Tensor
    grid: torch.Tensor


def texel_view(
    texels: TexelGeometry,
    view: ViewGeometry,
    depth_tolerance: float = 0.02,
    erode: int = 1,
    min_similarity: float = 0.0,
) -> TexelView:
    """Project texels into ``view`` and decide which it sees.

    A texel is visible when it faces the camera (similarity > ``min_similarity``), lies on the eroded foreground,
    and no surface within the (2 * erode + 1)² pixel window around its projection is nearer than the texel by more
    than ``depth_tolerance`` (in units of the mesh radius): bilinear sampling then never mixes in the background
    or an occluder.
    """
    idx = texels.index
    pos = texels.position.reshape(-1, 3).index_select(0, idx)
    nrm = texels.normal.reshape(-1, 3).index_select(0, idx)
    ok, xy, sim = visible_points(pos, nrm, view, depth_tolerance, erode, min_similarity)
    h, w = view.frags.face_id.shape
    size = texels.size
    visible = torch.zeros(size * size, dtype=torch.bool, device=idx.device)
    visible[idx] = ok
    sim_full = torch.zeros(size * size, dtype=torch.float32, device=idx.device)
    sim_full[idx] = torch.where(ok, sim, torch.zeros_like(sim)).float()
    xy_full = torch.zeros((size * size, 2), dtype=torch.float32, device=idx.device)
    xy_full[idx] = xy.float()
    vis_idx = visible.nonzero().squeeze(1)
    vxy = xy_full[vis_idx]
    grid = ggrid.pixels_to_grid(vxy, w, h)
    return TexelView(visible.reshape(size, size), sim_full.reshape(size, size), xy_full.reshape(size, size, 2),
                     (h, w), vis_idx, grid)


def sample_at(image: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """(H, W, C) image at (K, 2) grid_sample coordinates -> (K, C) float32, bilinear."""
    return F.grid_sample(image.permute(2, 0, 1)[None].float(), grid.to(image.device).reshape(1, 1, -1, 2),
                         mode="bilinear", padding_mode="border", align_corners=False)[0, :, 0].T


def inverse_render(image: torch.Tensor, tview: TexelView) -> torch.Tensor:
    """R^-1: (H, W, C) view image -> (T, T, C) texture (zero where the view does not see the texel).

    The image may be at any resolution (e.g. a latent at 1/8 of the view): texel positions are rescaled.
    """
    if image.ndim != 3:
        raise RenderError(f"image must have shape (H, W, C), got {tuple(image.shape)}")
    size = tview.visible.shape[0]
    c = image.shape[-1]
    vals = sample_at(image, tview.grid)
    out = torch.zeros((size * size, c), dtype=vals.dtype, device=image.device)
    out[tview.visible_index.to(image.device)] = vals
    return out.reshape(size, size, c)


def texel_views(texels: TexelGeometry, views: list[ViewGeometry], **kwargs) -> list[TexelView]:
    return [texel_view(texels, v, **kwargs) for v in views]


@dataclass
class TexelPoints:
    """The texels one further instance layer (``mesh.instance_layers()[1:]``) places, compactly: only the K texels
    it covers, since a layer holds the shared geometry only (a scene of many instances would otherwise keep one
    full-size texel geometry per instance).

    Attributes:
        index: (K,) flat texel indices.
        position: (K, 3) surface points on this layer's instances.
        normal: (K, 3) unit normals there.
    """

    index: torch.Tensor
    position: torch.Tensor
    normal: torch.Tensor

    def to(self, device) -> TexelPoints:
        return TexelPoints(self.index.to(device), self.position.to(device), self.normal.to(device))


#: The further instance layers' texel points by geometry, UVs and size, kept while their meshes live.
LAYER_CACHE = OwnedCache("instance texel points", max_bytes=2**29)


def instance_texel_points(mesh: GTexMesh, size: int) -> list[TexelPoints]:
    """:class:`TexelPoints` of every further instance layer of ``mesh`` at ``size``² ([] without shared
    instances); cached."""
    layers = mesh.instance_layers()[1:]
    if not layers:
        return []
    uvs = mesh.require_uvs("texturing or baking")
    key = (mesh.geometry_hash, hashlib.sha256(uvs.numpy().tobytes()).hexdigest(), int(size),
           hashlib.sha256(torch.cat(layers).numpy().tobytes()).hexdigest())
    hit = LAYER_CACHE.get(key, owner=mesh)
    if hit is not None:
        return hit
    out = []
    for owners in layers:
        frags = rasterize_uv(mesh, size, owners=owners)
        idx = frags.mask.reshape(-1).nonzero().squeeze(1)
        pos = interpolate(mesh.vertices, mesh.faces, frags).reshape(-1, 3)[idx]
        n = interpolate(mesh.vertex_normals, mesh.faces, frags).reshape(-1, 3)[idx]
        out.append(TexelPoints(idx, pos, n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)))
    return LAYER_CACHE.put(key, out, owner=mesh)


def instance_texel_view(mesh: GTexMesh, size: int, view: ViewGeometry, device=None, depth_tolerance: float = 0.02,
                        erode: int = 1, min_similarity: float = 0.0) -> TexelView:
    """What ``view`` sees of the ``size``² texels of ``mesh``, every instance that shares texels included: a
    texel is seen when the view sees it on any instance and is read where the view sees it most directly (the
    instance with the highest similarity). Without shared instances this is :func:`texel_view`."""
    best = texel_view(texel_geometry(mesh, size).to(device), view, depth_tolerance, erode, min_similarity)
    layers = instance_texel_points(mesh, size)
    if not layers:
        return best
    visible = best.visible.reshape(-1).clone()
    similarity = best.similarity.reshape(-1).clone()
    xy = best.xy.reshape(-1, 2).clone()
    for layer in layers:
        layer = layer.to(visible.device)
        ok, pxy, sim = visible_points(layer.position, layer.normal, view, depth_tolerance, erode, min_similarity)
        take = ok & (~visible[layer.index] | (sim.float() > similarity[layer.index]))
        at = layer.index[take]
        visible[at] = True
        similarity[at] = sim[take].float()
        xy[at] = pxy[take].float()
    h, w = best.view_size
    vis_idx = visible.nonzero().squeeze(1)
    return TexelView(visible.reshape(size, size), similarity.reshape(size, size), xy.reshape(size, size, 2),
                     (h, w), vis_idx, ggrid.pixels_to_grid(xy[vis_idx], w, h))


def lift_to_texels(image: torch.Tensor, mesh: GTexMesh, size: int, view: ViewGeometry) -> torch.Tensor:
    """(H, W, C) image on ``view`` -> (T, T, C): each texel takes the image where the view sees it, on any
    instance that shares it (the largest value where several are seen); 0 where the view sees it on none."""
    out = inverse_render(image, texel_view(texel_geometry(mesh, size), view)).reshape(size * size, -1)
    h, w = view.frags.face_id.shape
    for layer in instance_texel_points(mesh, size):
        ok, xy, _ = visible_points(layer.position, layer.normal, view)
        if bool(ok.any()):
            vals = sample_at(image, ggrid.pixels_to_grid(xy[ok].float(), w, h))
            at = layer.index[ok].to(out.device)
            out[at] = torch.maximum(out[at], vals.to(out.dtype))
    return out.reshape(size, size, -1)


#: Softmax temperature of the RGB bake (the sampler's decoded views, paper Eq. 5). At the paper's 1 the merge is
#: nearly an average (a texel keeps ~0.4 of a second view that sees it at cos 0.6 beside one at 0.8); at 0.05 a
#: texel comes from the view that saw it most directly, blended over a few degrees where two views tie
#: (benchmarks/bench_merge.py measures both).
BAKE_TEMPERATURE = 0.05


#: Softmax temperature of the latent alignment's z_unitex (Eq. 7), measured separately (bench_merge.py).
ALIGN_TEMPERATURE = 1.0


def softmax_weights(tviews: list[TexelView], temperature: float = BAKE_TEMPERATURE,
                    falloff: bool = True) -> torch.Tensor:
    """(N, T, T) per-view merge weights of :class:`TexelView` s (see :func:`similarity_softmax`)."""
    return similarity_softmax(torch.stack([t.similarity for t in tviews]), torch.stack([t.visible for t in tviews]),
                              temperature, falloff)


def similarity_softmax(similarity: torch.Tensor, visible: torch.Tensor, temperature: float = BAKE_TEMPERATURE,
                       falloff: bool = True) -> torch.Tensor:
    """Per-view weights over the views that see each texel (paper Eq. 5/7): softmax of similarity / temperature.

    With ``falloff`` (the default) the similarity also multiplies the weight (w_n ∝ s_n exp(s_n / temperature)):
    a view's weight falls to 0 as it sees the texel edge-on, instead of jumping from 0 to its share at its
    silhouette (which draws a seam there). similarity, visible: (N, T, T). Texels seen by no view get all-zero
    weights."""
    if not temperature > 0:  # also refuses NaN
        raise RenderError(f"merge temperature must be positive, got {temperature}")
    logits = similarity / temperature
    if falloff:
        logits = logits + torch.log(similarity.clamp_min(1e-6))
    logits = torch.where(visible, logits, torch.full_like(similarity, -torch.inf))
    any_vis = visible.any(dim=0)
    logits = torch.where(any_vis[None], logits, torch.zeros_like(logits))
    return torch.softmax(logits, dim=0) * any_vis[None]


def merge_textures(textures: torch.Tensor, tviews: list[TexelView], temperature: float = BAKE_TEMPERATURE,
                   falloff: bool = True):
    """Softmax merge of per-view textures (N, T, T, C) -> texture (T, T, C) and coverage (T, T) bool."""
    if textures.ndim != 4 or textures.shape[0] != len(tviews):
        raise RenderError(
            f"textures must have shape (N={len(tviews)}, T, T, C), got {tuple(textures.shape)}"
        )
    w = softmax_weights(tviews, temperature, falloff).to(textures.device)
    merged = (w[..., None] * textures).sum(dim=0)
    coverage = torch.stack([t.visible for t in tviews]).any(dim=0)
    return merged, coverage


def bake_views(mesh: GTexMesh, cameras: CameraSet, images: torch.Tensor, texture_size: int,
               temperature: float = BAKE_TEMPERATURE, views: list[ViewGeometry] | None = None,
               falloff: bool = True, **visibility) -> tuple[torch.Tensor, torch.Tensor]:
    """Decoding stage of Algorithm 1: R^-1 of each view image and the softmax merge (paper Eq. 5).

    Args:
        images: (N, H, W, C) view images in camera order, at any resolution (e.g. decoded views).
        texture_size: T of the output texture.
        views: the cameras' :class:`ViewGeometry` at the images' resolution, if already rendered.
    Returns:
        texture (T, T, C) and coverage (T, T) bool.
    """
    if images.ndim != 4 or images.shape[0] != len(cameras):
        raise RenderError(f"images must have shape (N={len(cameras)}, H, W, C), got {tuple(images.shape)}")
    h, w = images.shape[1:3]
    if views is None or tuple(views[0].frags.face_id.shape) != (h, w):
        views = [view_geometry(mesh, cam, w, h) for cam in cameras]
    tviews = [instance_texel_view(mesh, texture_size, v, **visibility) for v in views]
    per_view = torch.stack([inverse_render(img, tv) for img, tv in zip(images, tviews)])
    return merge_textures(per_view, tviews, temperature, falloff)
