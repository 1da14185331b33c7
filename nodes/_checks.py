"""Checks of node inputs shared by several nodes; they add the UI fix (which node to connect) to core errors."""

from __future__ import annotations

import math

import torch

from ..gtex_core.errors import GTexError
from ..gtex_core.mesh import GTexMesh, MissingUVsError


class NodeInputError(GTexError):
    """A value connected to a node input that the node cannot use; the message names the node and the input."""


def finite_numbers(node: str, **values) -> None:
    """Refuse NaN and infinity in FLOAT inputs before any work: the host's min/max check lets NaN through (every
    comparison with NaN is false) and never sees linked values, and either makes a black texture."""
    for name, value in values.items():
        if value is not None and not math.isfinite(float(value)):
            raise NodeInputError(f"{node}: {name} is {value}; give a finite number.")


def single_texture(image: torch.Tensor, name: str = "texture") -> torch.Tensor:
    """(1, T, T, 3) IMAGE -> (T, T, 3) float; refuses batches instead of silently taking the first."""
    if image.ndim != 4 or image.shape[-1] < 3:
        raise NodeInputError(f"{name} must be an IMAGE of shape (1, H, W, 3), got {tuple(image.shape)}")
    if image.shape[0] != 1:
        raise NodeInputError(
            f"{name} holds a batch of {image.shape[0]} images; connect a single texture (e.g. pick one with "
            "ImageFromBatch)."
        )
    return image[0, ..., :3].float()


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
    from ..gtex_core import memory_estimate as gmem
    from . import _host

    available, where = _host.available_memory(device)
    gmem.check_fits(node, what, int(estimate()), available, where, tuple(settings), estimate)
