"""Orbit cameras around the normalised mesh and the paper's camera sets.

Convention (the whole package): a camera at elevation e, azimuth a, distance r sits at r·(cos e·sin a, sin e, cos
e·cos a) and looks at the origin; azimuth 0 is the front (+Z), 90 the +X side, elevation 90 the top. Camera space is
x right, y up, looking down -z (OpenGL); image row 0 is the top. The right vector is (cos a, 0, -sin a) at every
elevation, so top and bottom views have a fixed, continuous orientation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import GTexError

# Supplementary Tab. "Viewpoints settings". Each set is printed as two column pairs; we read the left pair top to
# bottom, then the right pair, which gives the sampling set as azimuth 0/90/180/270 (front, right, back, left).
PAPER_SAMPLING = ((0, 0), (0, 90), (0, 180), (0, 270))
PAPER_INPAINTING = (
    (90, 0), (0, 45), (0, 315), (0, 135), (0, 225), (60, 0), (60, 45),
    (60, 315), (60, 90), (60, 270), (60, 135), (60, 225), (60, 180),
)
PAPER_IMG2IMG = ((0, 180), (0, 135), (0, 225), (0, 90), (0, 270), (0, 45), (0, 315), (0, 0))
PRESETS = {
    "sampling": PAPER_SAMPLING,
    "inpainting": PAPER_INPAINTING,
    "img2img": PAPER_IMG2IMG,
}


class CameraError(GTexError):
    """Invalid camera parameters; the message names the input and the fix."""


@dataclass(frozen=True)
class Camera:
    """One orbit camera. Angles in degrees; ``fov`` is the vertical field of view (perspective) and
    ``ortho_half_height`` the half height of the view volume (orthographic), both in normalised mesh units."""

    elevation: float
    azimuth: float
    distance: float
    projection: str = "perspective"
    fov: float = 40.0
    ortho_half_height: float = 1.0

    @property
    def position(self) -> torch.Tensor:
        """(3,) float64 camera centre in world space."""
        e, a = math.radians(self.elevation), math.radians(self.azimuth)
        return torch.tensor(
            [math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)], dtype=torch.float64
        ) * self.distance

    def basis(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(right, up, forward) unit vectors in world space, float64."""
        e, a = math.radians(self.elevation), math.radians(self.azimuth)
        forward = -torch.tensor(
            [math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)], dtype=torch.float64
        )
        right = torch.tensor([math.cos(a), 0.0, -math.sin(a)], dtype=torch.float64)
        up = torch.cross(right, forward, dim=0)
        return right, up, forward

    def world_to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """(P, 3) world points -> (P, 3) camera coordinates (x right, y up, z = depth along the view axis > 0)."""
        right, up, forward = (b.to(points.device, points.dtype) for b in self.basis())
        rel = points - self.position.to(points.device, points.dtype)
        return torch.stack([rel @ right, rel @ up, rel @ forward], dim=-1)

    def project(self, points: torch.Tensor, width: int, height: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Project (P, 3) world points to pixel coordinates.

        Returns:
            xy: (P, 2) pixel coordinates, pixel (i, j) has its centre at (i + 0.5, j + 0.5), row 0 at the top.
            depth: (P,) distance along the view axis (positive in front of the camera).
        """
        cam = self.world_to_camera(points)
        depth = cam[:, 2]
        if self.projection == "perspective":
            f = 1.0 / math.tan(math.radians(self.fov) / 2.0)
            safe = torch.where(depth.abs() > 1e-12, depth, torch.full_like(depth, 1e-12))
            nx, ny = cam[:, 0] * f / safe, cam[:, 1] * f / safe
        else:
            nx, ny = cam[:, 0] / self.ortho_half_height, cam[:, 1] / self.ortho_half_height
        aspect = width / height
        x = (nx / aspect + 1.0) * 0.5 * width
        y = (1.0 - ny) * 0.5 * height
        return torch.stack([x, y], dim=-1), depth

    def rays(self, width: int, height: int, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-pixel world rays through pixel centres: origins (H, W, 3) and unit directions (H, W, 3)."""
        right, up, forward = (b.to(dtype) for b in self.basis())
        aspect = width / height
        xs = ((torch.arange(width, dtype=dtype) + 0.5) / width * 2.0 - 1.0) * aspect
        ys = 1.0 - (torch.arange(height, dtype=dtype) + 0.5) / height * 2.0
        nx, ny = torch.meshgrid(xs, ys, indexing="xy")
        pos = self.position.to(dtype)
        if self.projection == "perspective":
            t = math.tan(math.radians(self.fov) / 2.0)
            d = nx[..., None] * t * right + ny[..., None] * t * up + forward
            d = d / d.norm(dim=-1, keepdim=True)
            o = pos.expand_as(d)
        else:
            o = pos + (nx[..., None] * right + ny[..., None] * up) * self.ortho_half_height
            d = forward.expand_as(o)
        return o.contiguous(), d.contiguous()

    def direction_to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """(P, 3) unit vectors from each world point towards the camera (constant for orthographic)."""
        if self.projection == "perspective":
            d = self.position.to(points.device, points.dtype) - points
            return d / d.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        forward = self.basis()[2].to(points.device, points.dtype)
        return (-forward).expand_as(points)


@dataclass(frozen=True)
class CameraSettings:
    """The user's parameters of a camera set, as given to :func:`make_camera_set` (before the per-size
    conversion): ``fov`` applies to the smaller image side, ``distance`` 0 means automatic framing."""

    projection: str = "perspective"
    fov: float = 40.0
    distance: float = 0.0
    ortho_half_height: float = 1.1


@dataclass(frozen=True)
class CameraSet:
    """An ordered set of cameras sharing an image size (the GTEX_CAMERAS value).

    ``settings`` are the parameters the set was made from, so :meth:`resized` and :meth:`with_views` rebuild it
    for another image size or other views without feeding the converted per-camera values back in as inputs.
    A set built from bare :class:`Camera` objects has ``settings`` None and is resized camera by camera.
    """

    cameras: tuple[Camera, ...]
    width: int
    height: int
    name: str = "custom"
    settings: CameraSettings | None = None

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self):
        return iter(self.cameras)

    def __getitem__(self, i):
        return self.cameras[i]

    def subset(self, indices) -> CameraSet:
        return CameraSet(tuple(self.cameras[i] for i in indices), self.width, self.height, self.name, self.settings)

    @property
    def views(self) -> tuple[tuple[float, float], ...]:
        """The (elevation, azimuth) pairs in degrees, in order."""
        return tuple((c.elevation, c.azimuth) for c in self.cameras)

    def with_views(self, views, name: str | None = None) -> CameraSet:
        """Other (elevation, azimuth) views with this set's image size and settings."""
        settings = self.settings or _settings_of(self.cameras[0], self.width, self.height)
        return make_camera_set(views, self.width, self.height, settings.projection, settings.fov, settings.distance,
                               settings.ortho_half_height, self.name if name is None else name)

    def resized(self, width: int, height: int) -> CameraSet:
        """The same views at ``width`` x ``height``, from the user's settings (the smaller side keeps its fov)."""
        if (width, height) == (self.width, self.height):
            return self
        settings = self.settings or _settings_of(self.cameras[0], self.width, self.height)
        return make_camera_set(self.views, width, height, settings.projection, settings.fov, settings.distance,
                               settings.ortho_half_height, self.name)


def _settings_of(camera: Camera, width: int, height: int) -> CameraSettings:
    """Settings that reproduce ``camera`` at ``width`` x ``height`` (for sets built from bare cameras)."""
    fov, ortho = camera.fov, camera.ortho_half_height
    if width < height:  # undo make_camera_set's conversion to the vertical side
        fov = math.degrees(2 * math.atan(math.tan(math.radians(fov) / 2) * width / height))
        ortho = ortho * width / height
    return CameraSettings(camera.projection, fov, camera.distance, ortho)


def framing_distance(fov: float, margin: float = 1.0) -> float:
    """Distance at which a perspective camera of vertical/smaller-side ``fov`` degrees frames the unit sphere."""
    return margin / math.sin(math.radians(fov) / 2.0)


def parse_angle_list(text: str, name: str) -> list[float]:
    """Parse "0, 90, 180" (commas/spaces/semicolons) into floats; names the input on error."""
    items = [t for t in text.replace(";", ",").replace(" ", ",").split(",") if t.strip()]
    try:
        values = [float(t) for t in items]
    except ValueError as exc:
        raise CameraError(f"{name}: could not read '{text}' as a comma-separated list of numbers ({exc}).") from None
    bad = [t.strip() for t, v in zip(items, values) if not math.isfinite(v)]
    if bad:
        raise CameraError(f"{name}: {', '.join(bad)} in '{text}' is not a finite number; give angles in degrees.")
    return values


def make_camera_set(
    views,
    width: int = 512,
    height: int = 512,
    projection: str = "perspective",
    fov: float = 40.0,
    distance: float = 0.0,
    ortho_half_height: float = 1.1,
    name: str = "custom",
) -> CameraSet:
    """Build a :class:`CameraSet` from (elevation, azimuth) pairs in degrees.

    Args:
        views: sequence of (elevation, azimuth).
        width, height: image size in pixels, positive multiples of 8 (latent diffusion works at 1/8).
        projection: "perspective" or "orthographic".
        fov: vertical field of view in degrees (perspective), applied to the smaller image side.
        distance: camera distance in normalised units (radius-1 mesh); 0 frames the unit sphere
            (perspective) or uses 3 (orthographic).
        ortho_half_height: half extent of the orthographic view volume.
    """
    for label, value in (("width", width), ("height", height)):
        if int(value) != value or value <= 0:
            raise CameraError(f"{label} must be a positive integer, got {value}.")
        if value % 8:
            raise CameraError(
                f"{label} must be a multiple of 8 (Stable Diffusion latents are 1/8 of the image), got {value}; "
                f"use {max(8, int(value / 8 + 0.5) * 8)}."
            )
    if projection not in ("perspective", "orthographic"):
        raise CameraError(f"projection must be 'perspective' or 'orthographic', got '{projection}'.")
    for label, setting in (("fov", fov), ("distance", distance), ("ortho_half_height", ortho_half_height)):
        if not math.isfinite(float(setting)):
            raise CameraError(f"{label} must be a finite number, got {setting}.")
    if projection == "perspective" and not (1.0 <= fov <= 170.0):
        raise CameraError(f"fov must be between 1 and 170 degrees, got {fov}.")
    if ortho_half_height <= 0:
        raise CameraError(f"ortho_half_height must be positive, got {ortho_half_height}.")
    if distance < 0:
        raise CameraError(f"distance must be positive (or 0 for automatic framing), got {distance}.")
    views = list(views)
    if not views:
        raise CameraError("the camera set is empty: give at least one (elevation, azimuth) view.")
    # fov is for the smaller side: convert to the vertical fov the projection uses.
    vfov = fov
    if projection == "perspective" and width < height:
        vfov = math.degrees(2 * math.atan(math.tan(math.radians(fov) / 2) * height / width))
    given_distance = distance
    if distance == 0:
        distance = framing_distance(fov) if projection == "perspective" else 3.0
    if projection == "perspective" and distance <= 1.0:
        raise CameraError(
            f"distance {distance} puts the camera inside the mesh's unit bounding sphere; use more than 1 (or 0)."
        )
    ortho_h = ortho_half_height * (height / width if width < height else 1.0)
    cams = []
    for i, (e, a) in enumerate(views):
        if not (-90.0 <= float(e) <= 90.0):
            raise CameraError(f"view {i}: elevation must lie in [-90, 90] degrees, got {e}.")
        if not math.isfinite(float(a)):
            raise CameraError(f"view {i}: azimuth must be a finite number of degrees, got {a}.")
        cams.append(Camera(float(e), float(a) % 360.0, float(distance), projection, vfov, ortho_h))
    settings = CameraSettings(projection, float(fov), float(given_distance), float(ortho_half_height))
    return CameraSet(tuple(cams), int(width), int(height), name, settings)


def preset_views(preset: str) -> tuple[tuple[float, float], ...]:
    if preset not in PRESETS:
        raise CameraError(f"unknown camera preset '{preset}'; choose one of {', '.join(PRESETS)} or custom lists.")
    return PRESETS[preset]


def views_from_lists(elevations: list[float], azimuths: list[float]) -> list[tuple[float, float]]:
    """Pair elevation and azimuth lists; a single elevation applies to every azimuth. Lengths must match."""
    if len(elevations) == 1 and len(azimuths) > 1:
        elevations = elevations * len(azimuths)
    if len(elevations) != len(azimuths):
        raise CameraError(
            f"elevations and azimuths must have the same length (or one elevation for all): got "
            f"{len(elevations)} elevations and {len(azimuths)} azimuths."
        )
    return list(zip(elevations, azimuths))
