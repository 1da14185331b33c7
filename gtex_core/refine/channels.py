"""Any per-view images baked into texture space: the sampler's merge for every material channel.

:func:`bake_channel` takes images aligned with a camera set's views (albedo, roughness, metallic, normals, emissive,
a mask; from another node or another pack's estimator) and merges them into the mesh's UVs the way the sampler
bakes its views (paper Eq. 5: the most direct view wins, edge-on views fall off, shared texels and instances
included), with an optional per-view mask of what each image holds, then fills the unseen texels as every stage
does. The channel's kind decides the arithmetic: colour is merged in linear light (sRGB-encoded images, as ComfyUI's
IMAGE holds them), data (roughness, metallic, masks) as it is, and normals as unit vectors, turned from each
camera's frame into the world's first when they are given per camera (what normal estimators predict), then into
the tangent-space normal map glTF reads (:func:`tangent_space_normals`).
"""

from __future__ import annotations

import torch

from .. import render as grender
from ..errors import GTexError
from ..geometry import GTexMesh
from ..render.cameras import CameraSet
from ..uv import fill as gfill

#: The kinds of channel :func:`bake_channel` merges (see the module docstring).
KINDS = ("colour", "data", "normal_camera", "normal_world")
#: A texel counts as seen by a view where that view's mask is above this.
MASK_THRESHOLD = 0.5
#: A view's merge weight below this does not count as mixing colours (the sRGB and linear mixes then differ by
#: less than 1/1000).
MIX_WEIGHT = 1e-3


class ChannelBakeError(GTexError):
    """Images, masks or cameras that do not fit together; the message names them and the fix."""


def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    """sRGB-encoded values in [0, 1] -> linear light."""
    x = x.clamp(0, 1)
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: torch.Tensor) -> torch.Tensor:
    """Linear light in [0, 1] -> sRGB-encoded values."""
    x = x.clamp(0, 1)
    return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.clamp_min(1e-12) ** (1 / 2.4) - 0.055)


def camera_normals_to_world(normals: torch.Tensor, cameras: CameraSet) -> torch.Tensor:
    """(N, H, W, 3) unit normals in each camera's frame (x right, y up, z towards the camera) -> world frame."""
    out = torch.empty_like(normals)
    for k, cam in enumerate(cameras):
        right, up, forward = (v.to(normals.dtype) for v in cam.basis())
        out[k] = normals[k, ..., :1] * right + normals[k, ..., 1:2] * up - normals[k, ..., 2:3] * forward
    return out


def _vertex_frames(mesh: GTexMesh) -> torch.Tensor:
    """(V, 4) the tangent frame of ``mesh``'s UVs (:func:`~..geometry.tangents.vertex_tangents` of its export
    normals: the frame Export GLB writes as ``TANGENT``)."""
    from ..geometry.tangents import vertex_tangents

    uvs = mesh.require_uvs("a tangent-space normal map")
    return torch.from_numpy(vertex_tangents(mesh.vertices.numpy(), mesh.export_normals.numpy(), uvs.numpy(),
                                            mesh.faces.numpy()))


def _texel_frames(mesh: GTexMesh, size: int, faces: torch.Tensor, frame: torch.Tensor):
    """The ``size``² texels that ``faces`` (one layer of :meth:`~..geometry.GTexMesh.instance_layers`) cover:
    (their (K,) flat indices, (K, 3) surface points, (K, 3) geometric normals (what the visibility test uses),
    and their tangent frames (T, B, N), each (K, 3))."""
    frags = grender.rasterize_uv(mesh, size, owners=faces)
    index = frags.mask.reshape(-1).nonzero().squeeze(1)

    def at(values):
        return grender.interpolate(values, mesh.faces, frags).reshape(size * size, -1)[index]

    unit = torch.nn.functional.normalize
    n = unit(at(mesh.export_normals), dim=-1)
    t = at(frame[:, :3])
    t = unit(t - n * (n * t).sum(-1, keepdim=True), dim=-1)
    hand = frame[:, 3][mesh.faces[frags.face_id.reshape(-1)[index].clamp_min(0), 0]]
    b = torch.cross(n, t, dim=-1) * hand[:, None]
    return index, at(mesh.vertices), unit(at(mesh.vertex_normals), dim=-1), (t, b, n)


def _to_tangent(value: torch.Tensor, tbn) -> torch.Tensor:
    t, b, n = tbn
    return torch.stack([(value * t).sum(-1), (value * b).sum(-1), (value * n).sum(-1)], dim=-1)


def tangent_space_normals(mesh: GTexMesh, world: torch.Tensor) -> torch.Tensor:
    """(T, T, 3) unit world-frame normals encoded 0.5 + 0.5 n -> the tangent-space normal map of ``mesh``'s UVs
    (glTF's convention, the frame :func:`~..geometry.tangents.vertex_tangents` gives and Export GLB writes as
    ``TANGENT``), in the frame of each texel's owning surface point; (0.5, 0.5, 1), the unperturbed normal,
    outside the charts."""
    size = int(world.shape[0])
    index, _, _, tbn = _texel_frames(mesh, size, mesh.texel_faces, _vertex_frames(mesh))
    out = torch.tensor([0.0, 0.0, 1.0]).repeat(size * size, 1)
    local = _to_tangent(world.float().reshape(-1, 3)[index] * 2.0 - 1.0, tbn)
    out[index] = local / local.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    return out.reshape(size, size, 3) * 0.5 + 0.5


def bake_channel(mesh: GTexMesh, cameras: CameraSet, images: torch.Tensor, texture_size: int, kind: str = "colour",
                 masks: torch.Tensor | None = None, temperature: float = grender.BAKE_TEMPERATURE,
                 fill: bool = True, tangent_space: bool = True,
                 views: list | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-view images merged into a texture of ``mesh``'s UVs.

    Args:
        mesh: the mesh with UVs.
        cameras: the N cameras the images were made from, in their order.
        images: (N, H, W, C) in [0, 1] (normals encoded as 0.5 + 0.5 n), any resolution.
        texture_size: T of the texture.
        kind: one of :data:`KINDS`.
        masks: optional (N, H, W) in [0, 1]: where each image holds a value (a texel counts as seen where its
            view's mask is above :data:`MASK_THRESHOLD`).
        temperature: the merge's softmax temperature (the sampler's bake by default).
        fill: give the texels no view saw the value of the surface near them (:func:`~..uv.fill_unpainted`).
        tangent_space: normals come back as a tangent-space normal map (each surface point's own frame, what
            glTF reads), else in the world frame.
        views: the cameras' :class:`~..render.ViewGeometry` at the images' size, when already rendered.
    Returns:
        texture (T, T, C) in [0, 1] (normals encoded as 0.5 + 0.5 n, unit length) and coverage (T, T) bool.

    Raises:
        ChannelBakeError: an unknown kind; images or masks whose shapes do not fit the cameras; normals without
            three channels.
    """
    if kind not in KINDS:
        raise ChannelBakeError(f"channel kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if images.ndim != 4 or images.shape[0] != len(cameras):
        raise ChannelBakeError(f"images must be a batch of {len(cameras)} views (N, H, W, C) like the camera set, "
                               f"got {tuple(images.shape)}; render or generate one image per camera")
    n, h, w, c = images.shape
    if masks is not None and (masks.ndim != 3 or tuple(masks.shape) != (n, h, w)):
        raise ChannelBakeError(f"masks must have shape ({n}, {h}, {w}) like the images, got {tuple(masks.shape)}")
    if kind.startswith("normal") and c < 3:
        raise ChannelBakeError(f"normal images need 3 channels (x, y, z encoded as 0.5 + 0.5 n), got {c}")
    mesh.require_uvs("Bake Views")
    values = images.float()
    if kind.startswith("normal"):
        values = values[..., :3] * 2.0 - 1.0
        if kind == "normal_camera":
            values = camera_normals_to_world(values, cameras)
    if views is None or len(views) != n or tuple(views[0].frags.face_id.shape) != (h, w):
        views = [grender.view_geometry(mesh, cam, w, h) for cam in cameras]
    if kind.startswith("normal"):
        per_view, visible, similarity = _normal_reads(mesh, views, values, masks, int(texture_size), tangent_space)
    else:
        tviews = [grender.instance_texel_view(mesh, int(texture_size), v) for v in views]
        per_view = torch.stack([grender.inverse_render(img, tv) for img, tv in zip(values, tviews)])
        visible = torch.stack([t.visible for t in tviews])
        if masks is not None:
            held = torch.stack([grender.inverse_render(m[..., None].float(), tv)[..., 0]
                                for m, tv in zip(masks, tviews)])
            visible = visible & (held > MASK_THRESHOLD)
        similarity = torch.stack([t.similarity for t in tviews])
    weights = grender.similarity_softmax(similarity, visible, temperature)
    merged = (weights[..., None] * per_view).sum(dim=0)
    coverage = visible.any(dim=0)
    if kind == "colour":
        # colours mix in linear light; where one view holds (nearly) all the weight the mix is that view's value
        # in either space, so only the texels several views share are converted
        counted = weights > MIX_WEIGHT
        mixed = counted.sum(dim=0) > 1
        if bool(mixed.any()):
            # only the (view, texel) pairs that count: about two per shared texel, not every view
            pick = counted & mixed[None]
            texel = torch.arange(merged.shape[0] * merged.shape[1]).reshape(merged.shape[:2]).expand_as(pick)[pick]
            w_pick = weights[pick]
            linear = torch.zeros(merged.shape[0] * merged.shape[1], 3)
            linear.index_add_(0, texel, srgb_to_linear(per_view[pick]) * w_pick[:, None])
            total = torch.zeros(merged.shape[0] * merged.shape[1]).index_add_(0, texel, w_pick)
            flat = mixed.reshape(-1)
            merged.reshape(-1, 3)[flat] = linear_to_srgb(linear[flat] / total[flat, None].clamp_min(1e-12))
    elif kind.startswith("normal"):
        merged = merged / merged.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        merged = torch.where(coverage[..., None], merged * 0.5 + 0.5, torch.zeros_like(merged))
    if fill:
        merged = gfill.fill_unpainted(mesh, merged, coverage)
        if kind.startswith("normal"):  # filled texels are averages: unit length again
            vec = merged * 2.0 - 1.0
            merged = vec / vec.norm(dim=-1, keepdim=True).clamp_min(1e-8) * 0.5 + 0.5
    return merged.clamp(0, 1), coverage


def _normal_reads(mesh: GTexMesh, views: list, normals: torch.Tensor, masks: torch.Tensor | None, size: int,
                  tangent_space: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per view, each texel's world normal read where the view sees it most directly, on any surface point that
    shares the texel (mirrored charts, instances), and turned into that point's own tangent frame (a mirrored
    point's frame is mirrored too, so both sides read alike in the map). Returns the (N, T, T, 3) reads, (N, T, T)
    visibility and similarity: what :func:`grender.instance_texel_view` and R^-1 give for other channels."""
    from ..support import grid as ggrid

    frame = _vertex_frames(mesh)
    layers = [_texel_frames(mesh, size, faces, frame) for faces in mesh.instance_layers()]
    reads = torch.zeros((len(views), size * size, 3))
    visible = torch.zeros((len(views), size * size), dtype=torch.bool)
    similarity = torch.zeros((len(views), size * size))
    for v, view in enumerate(views):
        h, w = view.frags.face_id.shape
        for index, pos, n_geo, tbn in layers:
            ok, xy, sim = grender.visible_points(pos, n_geo, view)
            grid = ggrid.pixels_to_grid(xy.float(), w, h)
            if masks is not None:
                ok = ok & (grender.sample_at(masks[v][..., None].float(), grid)[:, 0] > MASK_THRESHOLD)
            take = ok & (~visible[v, index] | (sim.float() > similarity[v, index]))
            if not bool(take.any()):
                continue
            value = grender.sample_at(normals[v], grid[take])
            if tangent_space:
                value = _to_tangent(value, tuple(x[take] for x in tbn))
            at_take = index[take]
            reads[v, at_take] = value
            visible[v, at_take] = True
            similarity[v, at_take] = sim[take].float()
    return reads.reshape(len(views), size, size, 3), visible.reshape(-1, size, size), \
        similarity.reshape(-1, size, size)
