"""Each material's own image cut from the atlas it was painted in as a tile (a file with one texture per material).

The loader lays a file's per-material UV squares side by side in one atlas (:mod:`..loading.tiles`); after the
painting, :func:`tile_images` resamples each tile back into an image of the material's own size, so the export
writes it into the material that had it, in the file's own UVs.
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry import MaterialTile
from .layout import UVError

#: Output rows resampled at once (bounds the sampling grid of a large image to a few tens of MB).
ROWS_PER_STEP = 512


def tile_images(texture: torch.Tensor, tiles: tuple[MaterialTile, ...]) -> list[np.ndarray]:
    """Each tile of ``texture`` as an image of the tile's own size.

    Args:
        texture: (T, T', 3) float in [0, 1], row 0 is v = 1: the atlas the tiles lie in.
        tiles: where each material's UV square lies in the atlas and its image's (width, height).
    Returns:
        Per tile, a (height, width, 3) uint8 image, row 0 at the material's v = 1 (bilinear; texel centres of
        the output mapped through the tile into the atlas).
    """
    if texture.ndim != 3 or texture.shape[-1] < 3:
        raise UVError(f"the atlas must have shape (H, W, 3), got {tuple(texture.shape)}")
    source = texture[..., :3].detach().cpu().float().permute(2, 0, 1)[None]  # (1, 3, H, W)
    out = []
    for tile in tiles:
        u0, v0, du, dv = tile.rect
        width, height = tile.size
        if width <= 0 or height <= 0:
            raise UVError(f"material {tile.name!r}: its image size {width}x{height} is not positive")
        image = np.empty((height, width, 3), dtype=np.uint8)
        u = u0 + (torch.arange(width, dtype=torch.float64) + 0.5) / width * du
        for top in range(0, height, ROWS_PER_STEP):
            rows = torch.arange(top, min(height, top + ROWS_PER_STEP), dtype=torch.float64)
            v = v0 + (1.0 - (rows + 0.5) / height) * dv
            # grid_sample's coordinates: -1 at the left/top edge of the atlas, +1 at the right/bottom
            gx = (2.0 * u - 1.0)[None, :].expand(len(rows), width)
            gy = (1.0 - 2.0 * v)[:, None].expand(len(rows), width)
            grid = torch.stack([gx, gy], dim=-1).float()[None]
            sampled = torch.nn.functional.grid_sample(source, grid, mode="bilinear", padding_mode="border",
                                                      align_corners=False)[0].permute(1, 2, 0)
            image[top:top + len(rows)] = (sampled.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).numpy()
        out.append(image)
    return out
