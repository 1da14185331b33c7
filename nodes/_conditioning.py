"""Per-view CONDITIONING: one prompt per camera, for the sampler (a batch of N) and the refiners (a batch of the
views one model call paints).

A CONDITIONING entry is ``[cond (B, L, C), {"pooled_output": (B, C), ...}]``. With B = 1 every view shares it
(the host repeats it to the batch). GTexViewPrompts makes B = N for its cameras and also stores the encoded prompt
of each direction under :data:`VIEW_PROMPTS_KEY`, so a node painting another camera set (the 13 inpainting views,
the 8 img2img views) picks each camera's prompt by its direction instead of by index. The host's
``repeat_to_batch_size`` would otherwise keep view 0's prompt for every single-view call, silently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..gtex_core.diffusion.view_prompts import ViewPrompts
from ..gtex_core.render.cameras import CameraSet
from ._checks import NodeInputError

VIEW_PROMPTS_KEY = "gtex_view_prompts"


def _same_length(conds: list[torch.Tensor]) -> list[torch.Tensor]:
    """Token sequences of different lengths (prompts over 75 tokens take several 77-token chunks) repeated to
    their least common multiple, as the host does when it batches conditionings (``CONDCrossAttn.concat``)."""
    length = math.lcm(*(int(c.shape[1]) for c in conds))
    return [c.repeat(1, length // int(c.shape[1]), 1) for c in conds]


@dataclass(frozen=True)
class EncodedViewPrompts:
    """The encoded prompt of each direction (stored in a CONDITIONING entry under :data:`VIEW_PROMPTS_KEY`).

    Attributes:
        prompts: the texts and the direction rule.
        cond: direction -> (1, L, C) text-encoder output.
        pooled: direction -> (1, C) pooled output, or None (text encoders without one).
    """

    prompts: ViewPrompts
    cond: dict[str, torch.Tensor]
    pooled: dict[str, torch.Tensor | None]

    def batch(self, cameras) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(N, L, C) cond and (N, C) pooled (or None), one row per camera in camera order."""
        directions = self.prompts.directions(cameras)
        cond = torch.cat(_same_length([self.cond[d] for d in directions]))
        pooled = [self.pooled[d] for d in directions]
        return cond, (torch.cat(pooled) if all(p is not None for p in pooled) else None)


def _count_error(node: str, what: str, batch: int, n: int) -> NodeInputError:
    return NodeInputError(
        f"{node}: the {what} CONDITIONING holds {batch} prompts, and the node paints {n} views; give it one prompt "
        f"(every view shares it) or one per view in camera order (GTexViewPrompts with the same camera set)."
    )


def _rows(opts: dict, cond: torch.Tensor, rows: list[int]) -> tuple[torch.Tensor, dict]:
    """The rows of ``cond`` and of a pooled output of the same batch."""
    opts = dict(opts)
    pooled = opts.get("pooled_output")
    if isinstance(pooled, torch.Tensor) and pooled.shape[0] == cond.shape[0]:
        opts["pooled_output"] = pooled[rows]
    return cond[rows], opts


def _from_table(opts: dict, cameras: CameraSet) -> list | None:
    """A GTexViewPrompts entry re-made for ``cameras`` (one row each, pooled output alike); None for other
    entries."""
    table = opts.get(VIEW_PROMPTS_KEY)
    if not isinstance(table, EncodedViewPrompts):
        return None
    c, pooled = table.batch(cameras)
    new = dict(opts)
    if pooled is not None:
        new["pooled_output"] = pooled
    return [c, new]


def for_views(conditioning, cameras: CameraSet, node: str, what: str):
    """The conditioning for sampling all of ``cameras`` as one batch: a GTexViewPrompts entry is re-made for these
    cameras (one row each), a one-prompt entry is shared, an entry with one prompt per camera is kept; any other
    batch size is refused before work starts. Returns a new list (the input is not changed)."""
    n = len(cameras)
    out = []
    for cond, opts in conditioning:
        entry = _from_table(opts, cameras)
        if entry is None and cond.shape[0] not in (1, n):
            raise _count_error(node, what, int(cond.shape[0]), n)
        out.append(entry or [cond, opts])
    return out


def for_batch(conditioning, cameras: CameraSet, indices, node: str, what: str):
    """The conditioning of cameras ``indices`` painted as one batch (a refiner's model call; a batch of one: a
    single view), chosen as :func:`for_views` chooses: one row per view, in the order of ``indices`` (a
    GTexViewPrompts entry re-made for them, the rows of an entry with one prompt per camera), a one-prompt entry
    shared. The host gives a batch's image i its conditioning's row i."""
    indices = [int(i) for i in indices]
    n = len(cameras)
    out = []
    for cond, opts in conditioning:
        entry = _from_table(opts, cameras.subset(indices))
        if entry is None:
            if cond.shape[0] == 1:
                entry = [cond, opts]
            elif cond.shape[0] == n:
                entry = list(_rows(opts, cond, indices))
            else:
                raise _count_error(node, what, int(cond.shape[0]), n)
        out.append(entry)
    return out
