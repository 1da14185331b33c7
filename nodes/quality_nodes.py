"""GTexTextureQuality: the weight-free measures of a texture inside the graph."""

from __future__ import annotations

import torch

from ..gtex_core.evaluation import coverage as gcov
from ..gtex_core.evaluation import reprojection as greproj
from ..gtex_core.evaluation import seams as gseams
from . import _host
from ._checks import require_uvs, single_texture


class GTexTextureQuality:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "mesh": ("GTEX_MESH", {"tooltip": "The mesh the texture belongs to (its UVs)."}),
                "texture": ("IMAGE", {"tooltip": "Texture (1, T, T, 3)."}),
            },
            "optional": {
                "coverage": ("MASK", {"tooltip": "Painted texels (a sampler or inpainting MASK output). Without "
                                                 "it coverage is not measured."}),
                "views": ("IMAGE", {"tooltip": "View images in camera order (e.g. the sampler's decoded views) "
                                               "to measure their cross-view disagreement."}),
                "cameras": ("GTEX_CAMERAS", {"tooltip": "The cameras of 'views'."}),
            },
        }

    RETURN_TYPES = ("IMAGE", "IMAGE", "STRING")
    RETURN_NAMES = ("coverage_map", "seam_map", "report")
    OUTPUT_TOOLTIPS = (
        "Painted texels show the texture, unpainted chart texels magenta, outside the charts dark grey.",
        "Seam samples on both sides of every UV seam, yellow (no jump) to red (strong colour jump).",
        "Coverage, unseen areas with the camera direction to add, seam ratio and view disagreement as text.",
    )
    FUNCTION = "measure"
    CATEGORY = "GenesisTex/quality"
    DESCRIPTION = ("Measure a texture without any model: painted share of the surface and the unseen areas, colour "
                   "jumps across UV seams, and (with views and cameras) how much the views disagree.")

    def measure(self, mesh, texture, coverage=None, views=None, cameras=None):
        tex = single_texture(texture)
        require_uvs(mesh, "GTexTextureQuality", "measuring a texture")
        if (views is None) != (cameras is None):
            raise gcov.QualityError("connect both 'views' and 'cameras' (the cameras the views were rendered "
                                    "from) to measure view disagreement, or neither")
        if coverage is not None:
            if coverage.ndim != 3 or coverage.shape[0] != 1 or tuple(coverage.shape[1:]) != tuple(tex.shape[:2]):
                raise gcov.QualityError(f"coverage must be a MASK of shape (1, {tex.shape[0]}, {tex.shape[1]}) "
                                        f"like the texture, got {tuple(coverage.shape)}")
            cov = coverage[0] > 0.5
        _host.check_interrupted()
        lines = []
        if coverage is not None:
            rep = gcov.coverage_report(mesh, cov)
            lines.append(f"coverage: {100 * rep.area_fraction:.1f} % of the surface "
                         f"({100 * rep.texel_fraction:.1f} % of chart texels)")
            lines += [f"unseen: {u.describe()}" for u in rep.unseen[:8]]
            cov_map = gcov.coverage_map(mesh, cov, tex)
        else:
            cov_map = gcov.coverage_map(mesh, torch.ones(tex.shape[:2], dtype=torch.bool), tex)
        seams = gseams.seam_report(mesh, tex)
        lines.append(f"seams: ratio {seams.ratio:.2f} (1 = invisible), mean jump {seams.seam_mean:.3f} over "
                     f"{seams.seam_edges} seam edges")
        if views is not None:
            _host.check_interrupted()
            cons = greproj.reprojection_consistency(mesh, cameras, views[..., :3].float())
            lines.append(f"view disagreement: {cons.mean_abs:.4f} mean |difference| on co-visible pixels "
                         f"({len(cons.pairs)} view pairs)")
        return (cov_map[None].contiguous(), gseams.seam_map(tex, seams)[None].contiguous(), "\n".join(lines))
