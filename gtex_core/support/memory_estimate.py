"""Memory a run's geometry work needs, from its sizes alone, so that a run that cannot fit is refused before it
starts (not killed by the system after sampling, taking a shared ComfyUI server down with it).

The coefficients are bytes per pixel or texel measured on the CPU (peak RSS, ``benchmarks/bench_limits.py``,
Dec 2026: spot 5.9k faces and the bunny 16k faces, 4 to 16 views, 256² to 1024² views, 1024² and 2048²
textures), rounded up: the estimates came out 10 to 60 % above the measured peaks. Model weights and activations are
not part of it (the host manages those).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import GTexError

#: Per view pixel, kept while the views are in use: fragments (face ids, barycentrics, depth), normals, UVs, the
#: depth hint and the decoded image (measured 49).
VIEW_PIXEL_BYTES = 64
#: Per pixel of the largest view, while one view is rasterized (measured 236).
RASTER_PIXEL_BYTES = 256
#: Per texel of the texture: the texel geometry (mask, positions, normals, indices), the merged texture and the
#: fill of unpainted texels (measured 80 to 110: 96 let a 256²-view run with a 1024² texture through 6 % low).
TEXEL_BYTES = 128
#: Allocator and interpreter overhead of the work, whatever its size (measured up to ~40 MB).
FIXED_BYTES = 64 * 2**20
#: Per texel per view: the view's projection of the texels and its inverse rendering (measured 47).
TEXEL_VIEW_BYTES = 56


class ResourceLimitError(GTexError):
    """A run would need more memory than its device has; raised before any work, with the settings to lower."""


def views_bytes(n_views: int, width: int, height: int) -> int:
    """N rendered views of ``width`` x ``height`` (the sampler keeps all; img2img holds one at a time)."""
    pixels = int(width) * int(height)
    return int(n_views) * pixels * VIEW_PIXEL_BYTES + pixels * RASTER_PIXEL_BYTES + FIXED_BYTES


def bake_bytes(n_views: int, texture_size: int) -> int:
    """The texel geometry of a ``texture_size``² texture and ``n_views`` views projected onto it."""
    texels = int(texture_size) ** 2
    return texels * (TEXEL_BYTES + int(n_views) * TEXEL_VIEW_BYTES)


def sampler_bytes(n_views: int, view_size: int, latent_texture_size: int, texture_size: int) -> int:
    """Texture-space sampling: the full-size views (hints, the bake), the latent views over N latent textures of
    ``latent_texture_size``² (kept through the bake), and the bake into ``texture_size``²."""
    return (views_bytes(n_views, view_size, view_size) + bake_bytes(n_views, latent_texture_size)
            + bake_bytes(n_views, texture_size))


def inpaint_bytes(n_views: int, view_size: int, texture_size: int) -> int:
    """Reference-based inpainting: every view of the set and its texel projection are kept for the epoch."""
    return views_bytes(n_views + 1, view_size, view_size) + bake_bytes(n_views, texture_size)


def img2img_bytes(view_size: int, texture_size: int) -> int:
    """The img2img epoch: one view at a time over the texel geometry."""
    return views_bytes(1, view_size, view_size) + bake_bytes(1, texture_size)


def gigabytes(n: float) -> str:
    return f"{n / 2**30:.1f} GB"


@dataclass(frozen=True)
class Setting:
    """A setting the user can lower: ``key`` (the estimate's argument), the value the run has, the smallest it
    may take, its step, and what to call it in the message (default: ``key``, the node's widget name)."""

    key: str
    value: int
    minimum: int
    step: int = 8
    label: str = ""


def check_fits(node: str, what: str, need: int, available: int, where: str, settings: tuple[Setting, ...],
               estimate) -> None:
    """Raise :class:`ResourceLimitError` when ``need`` bytes exceed ``available`` on ``where``.

    ``estimate(**{key: value})`` gives the need with one setting changed; the message names, for each setting, the
    largest value (halving from the current one) that fits, with what it needs.
    """
    if need <= available:
        return
    advice = []
    for s in settings:
        value = s.value
        while value > s.minimum:
            value = max(s.minimum, (value // 2) // s.step * s.step)
            smaller = estimate(**{s.key: value})
            if smaller <= available:
                advice.append(f"{s.label or s.key} to {value} (needs {gigabytes(smaller)})")
                break
    hint = ("lower " + " or ".join(advice)) if advice else "lower the sizes or use fewer views"
    raise ResourceLimitError(
        f"{node}: {what} needs about {gigabytes(need)} of {where}, and {gigabytes(available)} is available; "
        f"{hint}. Nothing was run."
    )
