"""Image-grid conventions in one place: UV -> pixel -> ``grid_sample`` coordinates, and window filters.

Conventions (the whole package): a (T, T) texture has row 0 at v = 1 (UVs are v-up, OpenGL/OBJ); pixel (i, j)
has its centre at (i + 0.5, j + 0.5) with row 0 at the top; ``grid_sample`` coordinates are in [-1, 1] with
``align_corners=False``. The window filters are kornia's grey-scale morphology with a flat square window; pixels
outside the image never win (geodesic border), so nothing erodes from the image border.
"""

from __future__ import annotations

import torch


def uv_to_pixels(uvs: torch.Tensor, width: int, height: int | None = None) -> torch.Tensor:
    """(..., 2) v-up UVs -> (..., 2) float64 pixel coordinates of a ``width`` x ``height`` image (row 0 = v 1)."""
    height = width if height is None else height
    return torch.stack([uvs[..., 0] * width, (1.0 - uvs[..., 1]) * height], dim=-1).double()


def uv_to_grid(uv: torch.Tensor) -> torch.Tensor:
    """(..., 2) v-up UVs -> (..., 2) ``grid_sample`` coordinates into a texture whose row 0 is v = 1."""
    return torch.stack([uv[..., 0] * 2.0 - 1.0, 1.0 - uv[..., 1] * 2.0], dim=-1)


def pixels_to_grid(xy: torch.Tensor, width: int, height: int) -> torch.Tensor:
    """(..., 2) pixel coordinates (row 0 at the top) -> (..., 2) ``grid_sample`` coordinates."""
    return torch.stack([xy[..., 0] / width * 2.0 - 1.0, xy[..., 1] / height * 2.0 - 1.0], dim=-1)


def _window_min(image: torch.Tensor, radius: int) -> torch.Tensor:
    import kornia

    k = 2 * int(radius) + 1
    kernel = torch.ones((k, k), dtype=image.dtype, device=image.device)
    return kornia.morphology.erosion(image, kernel)


def erode(mask: torch.Tensor, radius: int = 1) -> torch.Tensor:
    """(..., H, W) bool or {0, 1} mask -> (..., H, W) bool: pixels whose whole (2r + 1)² window is in the mask."""
    if radius <= 0:
        return mask.bool()
    shape = mask.shape
    flat = mask.reshape(-1, 1, *shape[-2:]).float()
    return (_window_min(flat, radius) > 0.5).reshape(shape)


def min_filter(values: torch.Tensor, radius: int = 1, inf_value: float = 1e9) -> torch.Tensor:
    """(H, W) float -> (H, W): the minimum over each pixel's (2r + 1)² window (+inf counts as ``inf_value``)."""
    if radius <= 0:
        return values
    return _window_min(values.nan_to_num(posinf=inf_value)[None, None].float(), radius)[0, 0]
