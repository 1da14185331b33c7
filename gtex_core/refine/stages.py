"""The paper's stages around their models: what the nodes and the evaluation's oracle pipeline both run.

Each stage takes the mesh, the cameras and the texture so far, and the model as a callable (the user's checkpoint
in a node, an analytic oracle in :mod:`gtex_core.evaluation.oracle`); it returns the texture, the coverage and what
it did. The steps every stage ends with live here once: texels no view painted take the colour of the painted
surface near them (not black), and in a local edit the texels outside the edit mask come back exactly as they were
(the feathered band blended) and count as painted, so no later stage repaints them. A node adds only the host's
side (models, conditioning, progress, interruption); the figures the evaluation publishes therefore come from the
code the users' graphs run.

Shapes: textures (T, T, 3) float in [0, 1]; coverage (T, T) bool; edit masks (T, T) in [0, 1] (1 = repaint).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .. import render as grender
from ..geometry import GTexMesh
from ..render.cameras import Camera, CameraSet
from ..uv import fill as gfill
from . import edit as gedit
from . import epochs as grefine


@dataclass(frozen=True)
class Edit:
    """A local re-texturing: the texture to keep, (T, T, 3), and where to repaint, (T, T) in [0, 1]."""

    texture: torch.Tensor
    mask: torch.Tensor

    @property
    def kept(self) -> torch.Tensor:
        """(T, T) bool: the texels no stage may repaint."""
        return self.mask == 0


def finish(mesh: GTexMesh, texture: torch.Tensor, coverage: torch.Tensor, edit: Edit | None = None,
           fill: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """The end of every painting stage: unpainted texels filled from nearby painted colour (``fill``), and with an
    ``edit`` the kept texels restored and counted as painted. Returns (texture, coverage); coverage still says
    which texels a view painted (plus the kept ones), so the next stage repaints the filled ones."""
    if fill:
        texture = gfill.fill_unpainted(mesh, texture, coverage)
    if edit is not None:
        texture = gedit.keep_outside(texture, edit.texture, edit.mask)
        coverage = coverage | edit.kept
    return texture, coverage


def bake_sampled_views(mesh: GTexMesh, cameras: CameraSet, decoded: torch.Tensor, texture_size: int,
                       merge_temperature: float, views=None, falloff: bool = True, edit: Edit | None = None,
                       fill: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """The end of texture-space sampling: the decoded views (N, H, W, 3) merged into a texture (the similarity
    softmax of ``merge_temperature``; ``views``: the cameras' geometry when it is already rendered), then
    :func:`finish`. Returns (texture, coverage)."""
    texture, coverage = grender.bake_views(mesh, cameras, decoded, int(texture_size), float(merge_temperature),
                                           views=views, falloff=falloff)
    return finish(mesh, texture, coverage, edit, fill)


def inpaint(mesh: GTexMesh, cameras: CameraSet, texture: torch.Tensor, coverage: torch.Tensor, reference: Camera,
            paint_fn, edit: Edit | None = None, fill: bool = True, **epoch_options) -> grefine.InpaintOutcome:
    """Reference-based inpainting (:func:`refine.inpaint_epoch`, ``epoch_options`` its settings) of the texels
    ``coverage`` leaves blank; kept texels of an ``edit`` are never blank. Then :func:`finish` (the texels of
    views skipped for a small blank area take the surface fill)."""
    painted = coverage.bool() if edit is None else coverage.bool() | edit.kept
    outcome = grefine.inpaint_epoch(mesh, cameras, texture, painted, reference, paint_fn, **epoch_options)
    outcome.texture, outcome.coverage = finish(mesh, outcome.texture, outcome.coverage, edit, fill)
    return outcome


def img2img(mesh: GTexMesh, cameras: CameraSet, texture: torch.Tensor, paint_fn, edit: Edit | None = None,
            **epoch_options) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """The img2img epoch (:func:`refine.img2img_epoch`, ``epoch_options`` its settings); with an ``edit`` the
    kept texels come back exactly. Returns (texture, the refined views in camera order)."""
    out, views = grefine.img2img_epoch(mesh, cameras, texture, paint_fn, **epoch_options)
    if edit is not None:
        out = gedit.keep_outside(out, edit.texture, edit.mask)
    return out, views
