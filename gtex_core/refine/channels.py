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
    and their tangent frames (T, B, N), each (K, 3)). A layer of every face is the cached texel geometry's."""
    if faces.numel() == mesh.num_faces and mesh.texel_faces.numel() == mesh.num_faces:
        tg = grender.texel_geometry(mesh, size)
        if tg.face is not None and tg.bary is not None:
            return _frames_at(mesh, tg.index, tg.face, tg.bary, frame, tg.position.reshape(-1, 3)[tg.index],
                              tg.normal.reshape(-1, 3)[tg.index])
    frags = grender.rasterize_uv(mesh, size, owners=faces)
    index = frags.mask.reshape(-1).nonzero().squeeze(1)
    face, bary = frags.face_id.reshape(-1)[index], frags.bary.reshape(-1, 3)[index]
    return _frames_at(mesh, index, face, bary, frame)


def _frames_at(mesh: GTexMesh, index, face, bary, frame, position=None, geo_normal=None):
    def at(values):
        corners = mesh.faces[face]
        return sum(values[corners[:, k]].float() * bary[:, k:k + 1] for k in range(3))

    unit = torch.nn.functional.normalize
    n = unit(at(mesh.export_normals), dim=-1)
    t = at(frame[:, :3])
    t = unit(t - n * (n * t).sum(-1, keepdim=True), dim=-1)
    b = torch.cross(n, t, dim=-1) * frame[:, 3][mesh.faces[face, 0]][:, None]
    position = at(mesh.vertices) if position is None else position
    geo_normal = unit(at(mesh.vertex_normals), dim=-1) if geo_normal is None else geo_normal
    return index, position, geo_normal, (t, b, n)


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
        fill: give the texels no view saw the value of the surface near them (:func:`~..uv.fill_unpainted`); in a
            tangent-space normal map, the unperturbed normal (0.5, 0.5, 1).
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
    if not temperature > 0:  # also refuses NaN
        raise ChannelBakeError(f"merge temperature must be positive, got {temperature}")
    mesh.require_uvs("Bake Views")
    values = images.float()
    if kind.startswith("normal"):
        values = values[..., :3] * 2.0 - 1.0
        if kind == "normal_camera":
            values = camera_normals_to_world(values, cameras)
    if views is None or len(views) != n or tuple(views[0].frags.face_id.shape) != (h, w):
        views = [grender.view_geometry(mesh, cam, w, h) for cam in cameras]
    size = int(texture_size)
    if kind.startswith("normal"):
        texel, similarity, read = _normal_reads(mesh, views, values, masks, size, tangent_space)
    else:
        texel, similarity, read = _view_reads(mesh, views, values, masks, size)
    merged, weight, coverage = _softmax_merge(texel, similarity, read, size * size, temperature)
    if kind == "colour":
        # colours mix in linear light; where one view holds (nearly) all the weight the mix is that view's value
        # in either space, so only the reads of texels several views share are converted
        counted = weight > MIX_WEIGHT
        mixed = torch.zeros(size * size, dtype=torch.int32).index_add_(0, texel, counted.int()) > 1
        pick = counted & mixed[texel]
        if bool(pick.any()):
            at, w_pick = texel[pick], weight[pick]
            linear = torch.zeros(size * size, 3).index_add_(0, at, srgb_to_linear(read[pick]) * w_pick[:, None])
            total = torch.zeros(size * size).index_add_(0, at, w_pick)
            merged[mixed] = linear_to_srgb(linear[mixed] / total[mixed, None].clamp_min(1e-12))
    elif kind.startswith("normal"):
        merged = merged / merged.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        merged = torch.where(coverage[:, None], merged * 0.5 + 0.5, torch.zeros_like(merged))
    merged, coverage = merged.reshape(size, size, -1), coverage.reshape(size, size)
    if fill and kind.startswith("normal") and tangent_space:
        # a neighbour's tangent-space value is read in its own frame, across a chart seam another one: a texel no
        # view saw keeps the surface's own normal
        merged = torch.where(coverage[..., None], merged, torch.tensor([0.5, 0.5, 1.0]))
    elif fill:
        merged = gfill.fill_unpainted(mesh, merged, coverage)
        if kind.startswith("normal"):  # filled texels are averages: unit length again
            vec = merged * 2.0 - 1.0
            merged = vec / vec.norm(dim=-1, keepdim=True).clamp_min(1e-8) * 0.5 + 0.5
    return merged.clamp(0, 1), coverage


def _softmax_merge(texel: torch.Tensor, similarity: torch.Tensor, read: torch.Tensor, texels: int,
                   temperature: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The sampler's merge (:func:`~..render.similarity_softmax`, with its fall-off) on the reads alone: E reads
    ((E,) flat texel index, similarity, (E, C) value) instead of every view's full texture, since a texel is seen by
    a few views only. Returns the (texels, C) merge, each read's (E,) weight and the (texels,) coverage."""
    logits = similarity / temperature + torch.log(similarity.clamp_min(1e-6))
    peak = torch.full((texels,), -torch.inf).scatter_reduce_(0, texel, logits, "amax")
    e = torch.exp(logits - peak[texel])
    total = torch.zeros(texels).index_add_(0, texel, e)
    weight = e / total[texel]
    merged = torch.zeros(texels, read.shape[1]).index_add_(0, texel, read * weight[:, None])
    return merged, weight, total > 0


def _view_reads(mesh: GTexMesh, views: list, values: torch.Tensor, masks: torch.Tensor | None,
                size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Every view's reads of the texels it sees (R^-1 at those texels, on every instance that shares them, as
    :func:`~..render.instance_texel_view` gives them): (E,) flat texel indices, similarities and (E, C) values."""
    texel, similarity, read = [], [], []
    for v, view in enumerate(views):
        tv = grender.instance_texel_view(mesh, size, view)
        ok = None
        if masks is not None:
            ok = grender.sample_at(masks[v][..., None].float(), tv.grid)[:, 0] > MASK_THRESHOLD
        index, grid = (tv.visible_index, tv.grid) if ok is None else (tv.visible_index[ok], tv.grid[ok])
        texel.append(index)
        similarity.append(tv.similarity.reshape(-1)[index].float())
        read.append(grender.sample_at(values[v], grid).float())
    return torch.cat(texel), torch.cat(similarity), torch.cat(read)


def _normal_reads(mesh: GTexMesh, views: list, normals: torch.Tensor, masks: torch.Tensor | None, size: int,
                  tangent_space: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per view, each texel's world normal read where the view sees it most directly, on any surface point that
    shares the texel (mirrored charts, instances), and turned into that point's own tangent frame (a mirrored
    point's frame is mirrored too, so both sides read alike in the map). Returns what :func:`_view_reads` does."""
    from ..support import grid as ggrid

    frame = _vertex_frames(mesh)
    layers = [_texel_frames(mesh, size, faces, frame) for faces in mesh.instance_layers()]
    texel, similarity, read = [], [], []
    for v, view in enumerate(views):
        h, w = view.frags.face_id.shape
        # several layers: a texel keeps the read of the point this view sees most directly
        shared = len(layers) > 1
        reads = torch.zeros((size * size if shared else 0, 3))
        best = torch.full((size * size if shared else 0,), -1.0)
        for index, pos, n_geo, tbn in layers:
            ok, xy, sim = grender.visible_points(pos, n_geo, view)
            grid = ggrid.pixels_to_grid(xy.float(), w, h)
            if masks is not None:
                ok = ok & (grender.sample_at(masks[v][..., None].float(), grid)[:, 0] > MASK_THRESHOLD)
            if shared:
                ok = ok & (sim.float() > best[index])
            take = ok.nonzero().squeeze(1)
            if take.numel() == 0:
                continue
            value = grender.sample_at(normals[v], grid[take])
            if tangent_space:
                value = _to_tangent(value, tuple(x[take] for x in tbn))
            if not shared:
                texel.append(index[take])
                similarity.append(sim[take].float())
                read.append(value)
            else:
                reads[index[take]] = value
                best[index[take]] = sim[take].float()
        if shared:
            at = (best >= 0).nonzero().squeeze(1)
            texel.append(at)
            similarity.append(best[at])
            read.append(reads[at])
    if not texel:
        return torch.zeros(0, dtype=torch.long), torch.zeros(0), torch.zeros(0, 3)
    return torch.cat(texel), torch.cat(similarity), torch.cat(read)
