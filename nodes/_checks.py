"""Checks of node inputs shared by several nodes; they add the UI fix (which node to connect) to core errors."""

from __future__ import annotations

import math

import torch

from ..gtex_core.errors import GTexError
from ..gtex_core.geometry import GTexMesh, MissingUVsError


class NodeInputError(GTexError):
    """A value connected to a node input that the node cannot use; the message names the node and the input."""


def finite_numbers(node: str, **values) -> None:
    """Refuse NaN and infinity in FLOAT inputs before any work: the host's min/max check lets NaN through (every
    comparison with NaN is false) and never sees linked values, and either makes a black texture."""
    for name, value in values.items():
        if value is not None and not math.isfinite(float(value)):
            raise NodeInputError(f"{node}: {name} is {value}; give a finite number.")


def finite_values(node: str | None, name: str, values: torch.Tensor, unit: str = "pixels",
                  channels: bool = False, fix: str = "") -> None:
    """Refuse NaN and infinity in an IMAGE or MASK input before any work: they pass every range check and
    ``clamp`` (NaN stays NaN), then come out as a black texture or as a mask that "covers nothing". ``channels``:
    the last axis holds a pixel's channels (an IMAGE), so the count is of pixels, not of values. The message
    names ``node``, the input, how many ``unit`` are affected and ``fix`` (default: where such values come from)."""
    nan, inf = torch.isnan(values), torch.isinf(values)
    if channels and values.ndim:
        nan, inf = nan.any(-1), inf.any(-1)
    n_nan, n_inf = int(nan.sum()), int(inf.sum())
    if not n_nan and not n_inf:
        return
    what = " and ".join(part for part in (f"NaN values at {n_nan}" if n_nan else "",
                                          f"infinite values at {n_inf}" if n_inf else "") if part)
    fix = fix or ("give values in [0, 1]: check the node that made it (a division by zero, or an fp16 VAE decode "
                  "that overflowed, gives NaN)")
    prefix = f"{node}: " if node else ""
    raise NodeInputError(f"{prefix}{name} has {what} {unit} (of {int(nan.numel())}); {fix}.")


def single_texture(image: torch.Tensor, name: str = "texture", node: str | None = None) -> torch.Tensor:
    """(1, T, T, 3) IMAGE -> (T, T, 3) float; refuses batches instead of silently taking the first, and NaN or
    infinite texels (:func:`finite_values`). ``node`` prefixes the messages."""
    prefix = f"{node}: " if node else ""
    if image.ndim != 4 or image.shape[-1] < 3:
        raise NodeInputError(f"{prefix}{name} must be an IMAGE of shape (1, H, W, 3), got {tuple(image.shape)}")
    if image.shape[0] != 1:
        raise NodeInputError(
            f"{prefix}{name} holds a batch of {image.shape[0]} images; connect a single texture (e.g. pick one "
            "with ImageFromBatch)."
        )
    texture = image[0, ..., :3].float()
    finite_values(node, name, texture, "texels", channels=True)
    return texture


def require_uvs(mesh: GTexMesh, node: str, purpose: str) -> torch.Tensor:
    """The mesh's (V, 2) UVs, or a :class:`MissingUVsError` that names ``node`` and the node that makes UVs."""
    try:
        return mesh.require_uvs(purpose)
    except MissingUVsError as exc:
        raise MissingUVsError(f"{node}: {exc} Connect the mesh through GTexUVUnwrap first.") from None


def check_memory(node: str, what: str, estimate, settings: tuple = (), device=None) -> None:
    """Refuse a run whose geometry work cannot fit ``device``'s memory (None: the CPU), before it starts.

    ``estimate(**changes)`` gives the bytes needed, with any of ``settings`` (``memory_estimate.Setting``) changed;
    the error names the largest value of each setting that fits."""
    from ..gtex_core.support import memory_estimate as gmem
    from . import _host

    available, where = _host.available_memory(device)
    gmem.check_fits(node, what, int(estimate()), available, where, tuple(settings), estimate)
