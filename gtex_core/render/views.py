"""Rendering R (texture -> view) and the maps of a view: rasterized geometry, depth hints, normals, textured renders.

Textures are channel-last ``(T, T, C)`` tensors (any C: RGB images or 4-channel latent textures); row 0 is v = 1.
:func:`view_geometry` rasterizes a view once (:class:`ViewGeometry`: face ids, depth, UVs, normals, similarity);
everything a view shows is sampled through it. The inverse direction is :mod:`.texels`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .. import LOGGER_NAME
from ..errors import GTexError
from ..geometry import GTexMesh, MissingUVsError
from ..support import grid as ggrid
from .cameras import Camera, CameraSet
from .raster import Fragments, interpolate, rasterize, rasterize_view


class RenderError(GTexError):
    """Invalid render inputs; the message names the input and the fix."""


@dataclass
class ViewGeometry:
    """Everything a view needs that does not depend on the texture.

    Attributes:
        frags: rasterization of the view.
        uv: (H, W, 2) per-pixel UV (zero on background) or None when the mesh has no UVs.
        normal: (H, W, 3) unit world-space normal (zero on background).
        similarity: (H, W) cosine between the normal and the direction to the camera (0 on background).
    """

    camera: Camera
    frags: Fragments
    uv: torch.Tensor | None
    normal: torch.Tensor
    similarity: torch.Tensor

    @property
    def mask(self) -> torch.Tensor:
        return self.frags.mask


def view_geometry(mesh: GTexMesh, camera: Camera, width: int, height: int, device=None) -> ViewGeometry:
    """Rasterize ``mesh`` from ``camera`` and interpolate UVs, normals and view similarity."""
    device = device or mesh.vertices.device
    verts = mesh.vertices.to(device)
    faces = mesh.faces.to(device)
    frags = rasterize_view(verts, faces, camera, width, height)
    n = interpolate(mesh.vertex_normals.to(device), faces, frags)
    n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    pos = interpolate(verts, faces, frags)
    to_cam = camera.direction_to_camera(pos.reshape(-1, 3).double()).float().reshape(pos.shape)
    sim = (n * to_cam).sum(-1) * frags.mask
    uv = None if mesh.uvs is None else interpolate(mesh.uvs.to(device), faces, frags)
    return ViewGeometry(camera, frags, uv, n * frags.mask[..., None], sim)


def render_geometry(mesh: GTexMesh, cameras: CameraSet, device=None) -> list[ViewGeometry]:
    return [view_geometry(mesh, cam, cameras.width, cameras.height, device) for cam in cameras]


def depth_hint(view: ViewGeometry, far_level: float = 0.1) -> torch.Tensor:
    """(H, W) depth-ControlNet hint: normalised inverse depth, nearest foreground 1, farthest ``far_level``,
    background 0 (``far_level`` > 0 keeps the far silhouette distinct from the background)."""
    mask = view.mask
    if not bool(mask.any()):
        return torch.zeros(mask.shape, dtype=torch.float32, device=mask.device)
    inv = torch.where(mask, 1.0 / view.frags.depth.clamp_min(1e-6), torch.zeros_like(view.frags.depth))
    lo, hi = inv[mask].min(), inv[mask].max()
    t = (inv - lo) / (hi - lo).clamp_min(1e-12)
    return torch.where(mask, far_level + (1.0 - far_level) * t, torch.zeros_like(t))


def normal_map(view: ViewGeometry) -> torch.Tensor:
    """(H, W, 3) camera-space normal map in [0, 1] (x right, y up, z towards the camera; background 0)."""
    right, up, forward = (b.float().to(view.normal.device) for b in view.camera.basis())
    n = view.normal
    cam_n = torch.stack([n @ right, n @ up, -(n @ forward)], dim=-1)
    return ((cam_n + 1.0) * 0.5) * view.mask[..., None]


def sample_texture(texture: torch.Tensor, uv: torch.Tensor, mode: str = "bilinear") -> torch.Tensor:
    """Sample a (T, T, C) texture at (..., 2) v-up UVs -> (..., C). Row 0 of the texture is v = 1."""
    if texture.ndim != 3:
        raise RenderError(f"texture must have shape (T, T, C), got {tuple(texture.shape)}")
    shape = uv.shape[:-1]
    grid = ggrid.uv_to_grid(uv).reshape(1, 1, -1, 2)
    tex = texture.permute(2, 0, 1)[None].to(uv.device, torch.float32)
    out = F.grid_sample(tex, grid.float(), mode=mode, padding_mode="border", align_corners=False)
    return out[0, :, 0].T.reshape(*shape, texture.shape[-1])


def render_texture(view: ViewGeometry, texture: torch.Tensor, background=0.0) -> torch.Tensor:
    """R: (T, T, C) texture -> (H, W, C) view; background pixels get ``background`` (scalar or (C,))."""
    if view.uv is None:
        raise MissingUVsError("the mesh has no UVs, which rendering a texture needs; unwrap it first (uv.unwrap).")
    img = sample_texture(texture, view.uv)
    bg = torch.as_tensor(background, dtype=img.dtype, device=img.device).expand_as(img)
    return torch.where(view.mask[..., None], img, bg)


_DEVICE_OK: dict[str, bool] = {}


def geometry_device(device=None) -> torch.device:
    """The device geometry work runs on: ``device`` (the model's) when the rasterizer's ops run there, else the
    CPU with one log line (e.g. int64 ``scatter_reduce`` on Apple MPS). See the README for the op list."""
    if device is None:
        return torch.device("cpu")
    device = torch.device(device)
    if device.type == "cpu":
        return device
    key = str(device)
    if key not in _DEVICE_OK:
        try:
            # one triangle through every op the rasterizer and the texel projection use
            xy = torch.tensor([[1.0, 1.0], [6.0, 1.0], [1.0, 6.0]], dtype=torch.float64, device=device)
            faces = torch.tensor([[0, 1, 2]], dtype=torch.int64, device=device)
            frags = rasterize(xy, torch.ones(3, dtype=torch.float64, device=device), faces, 8, 8, perspective=False)
            _ = interpolate(xy.float(), faces, frags)
            _DEVICE_OK[key] = bool(frags.mask.any())
        except (RuntimeError, NotImplementedError, TypeError) as exc:
            logging.getLogger(LOGGER_NAME).warning(
                "GenesisTex: geometry runs on the CPU: %s lacks an op the rasterizer uses (%s)", device,
                str(exc).splitlines()[0][:160])
            _DEVICE_OK[key] = False
    return device if _DEVICE_OK[key] else torch.device("cpu")


def visible_points(points: torch.Tensor, normals: torch.Tensor, view: ViewGeometry, depth_tolerance: float = 0.02,
                   erode: int = 1, min_similarity: float = 0.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Which surface points (K, 3) with unit normals (K, 3) ``view`` sees (the test of :func:`texel_view`).

    Returns ``visible`` (K,) bool, ``xy`` (K, 2) pixel coordinates in the view and ``similarity`` (K,) cosine to
    the camera. Used for texels (R^-1) and for another view's pixels (reprojection between views).
    """
    cam = view.camera
    h, w = view.frags.face_id.shape
    xy, z = cam.project(points, w, h)
    sim = (normals * cam.direction_to_camera(points)).sum(-1)
    depth = view.frags.depth
    # the nearest surface in the window (background is +inf and never wins) and the eroded foreground
    near = ggrid.min_filter(depth, erode)
    fg = ggrid.erode(view.mask, erode)
    px = xy[:, 0].floor().long()
    py = xy[:, 1].floor().long()
    inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
    flat = (py.clamp(0, h - 1) * w + px.clamp(0, w - 1))
    ok = inside & fg.reshape(-1)[flat] & (z <= near.reshape(-1)[flat] + depth_tolerance) & (sim > min_similarity)
    return ok, xy, sim


@dataclass
class ViewMaps:
    """Per-view maps of a camera set, batched in view order.

    Attributes:
        depth: (N, H, W) depth-ControlNet hint (near bright, background 0).
        normal: (N, H, W, 3) camera-space normals in [0, 1].
        mask: (N, H, W) float foreground.
        similarity: (N, H, W) cosine to the camera (0 on background).
        color: (N, H, W, 3) the textured (or, without a texture, shaded) rendering.
    """

    depth: torch.Tensor
    normal: torch.Tensor
    mask: torch.Tensor
    similarity: torch.Tensor
    color: torch.Tensor


def shaded(view: ViewGeometry, background: float = 1.0) -> torch.Tensor:
    """(H, W, 3) grey headlight shading for meshes without a texture."""
    g = (0.25 + 0.75 * view.similarity.clamp_min(0))[..., None].expand(*view.similarity.shape, 3)
    return torch.where(view.mask[..., None], g, torch.full_like(g, background))


def render_view_maps(mesh: GTexMesh, cameras: CameraSet, texture: torch.Tensor | None = None,
                     background: float = 1.0, on_view=None) -> ViewMaps:
    """Render depth hints, normals, masks and colour for every camera. ``texture`` (T, T, 3) is used when given,
    else the mesh's own texture, else grey shading. ``on_view(i)`` is called after each view (progress)."""
    if texture is None and mesh.uvs is not None:
        texture = mesh.texture
    if texture is not None:
        mesh.require_uvs("rendering a texture")
    out: dict[str, list[torch.Tensor]] = {k: [] for k in ("depth", "normal", "mask", "similarity", "color")}
    for i, cam in enumerate(cameras):
        v = view_geometry(mesh, cam, cameras.width, cameras.height)
        out["depth"].append(depth_hint(v))
        out["normal"].append(normal_map(v))
        out["mask"].append(v.mask.float())
        out["similarity"].append(v.similarity)
        out["color"].append(shaded(v, background) if texture is None else render_texture(v, texture, background))
        if on_view is not None:
            on_view(i)
    return ViewMaps(**{k: torch.stack(vals) for k, vals in out.items()})
