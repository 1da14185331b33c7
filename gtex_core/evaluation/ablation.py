"""The paper's ablations (Sec. 4.4) on the oracle pipeline, as rows and Markdown tables.

Two studies per mesh: consistency in texture-space sampling (style consistency and dynamic alignment switched on
and off, sampling only, on the close 0/15/35/45° views of :data:`CONSISTENCY_VIEWS`) and texture refinement
(inpainting and img2img switched on and off on the paper's sampling views, Tab. 3). :func:`run_ablation` runs them
with :mod:`gtex_core.evaluation.oracle` and its weight-free measures, :func:`ablation_table` formats the rows, and
:func:`default_meshes` gives the meshes used when none are named: the demo mesh shipped in the package
(:data:`DEFAULT_MESHES`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from .. import DEMO_MESH
from ..geometry import GTexMesh
from ..loading import load_mesh
from .oracle import (
    EvaluationError,
    Measures,
    PipelineConfig,
    evaluation_mesh,
    ground_truth_texture,
    measure,
    run_pipeline,
)

# The ablation's default meshes: the package's own (``gtex_core.ASSETS_DIR`` is the one place that knows where).
DEFAULT_MESHES = (DEMO_MESH,)

# The paper's consistency ablation views (Sec. 4.4): close azimuths, so the views share content.
CONSISTENCY_VIEWS = ((0, 0), (0, 15), (0, 35), (0, 45))

CONSISTENCY_ABLATIONS: tuple[tuple[str, dict], ...] = tuple(
    (label, {"style_consistency": sc, "dynamic_alignment": da, "inpainting": False, "img2img": False,
             "sampling_views": CONSISTENCY_VIEWS})
    for label, sc, da in (("no consistency", False, False), ("style consistency", True, False),
                          ("dynamic alignment", False, True), ("style consistency + dynamic alignment", True, True)))
REFINEMENT_ABLATIONS: tuple[tuple[str, dict], ...] = tuple(
    (label, {"inpainting": ip, "img2img": i2i})
    for label, ip, i2i in (("sampling only", False, False), ("+ img2img", False, True),
                           ("+ inpainting", True, False), ("+ inpainting + img2img (full)", True, True)))


@dataclass
class AblationRow:
    """One measured variant: the mesh's name, the study, the variant's label and its :class:`Measures`."""

    mesh: str
    study: str  # "consistency" or "refinement"
    variant: str
    measures: Measures


def default_meshes() -> list[tuple[str, GTexMesh]]:
    """(file name, evaluation mesh) of the meshes shipped with the package that :func:`run_ablation` uses when no
    mesh is named (:data:`DEFAULT_MESHES`), prepared by :func:`~gtex_core.evaluation.oracle.evaluation_mesh`."""
    out = []
    for path in DEFAULT_MESHES:
        if not path.is_file():
            raise EvaluationError(f"the default ablation mesh {path} is missing from the installed package; name the "
                                  "meshes to evaluate instead")
        out.append((path.name, evaluation_mesh(load_mesh(str(path)))))
    return out


def run_ablation(meshes: list[tuple[str, GTexMesh]], base: PipelineConfig = PipelineConfig(),
                 studies=(("consistency", CONSISTENCY_ABLATIONS), ("refinement", REFINEMENT_ABLATIONS)),
                 on_row=None) -> list[AblationRow]:
    """The paper's two ablations on each (name, mesh) (meshes with UVs, e.g. from :func:`default_meshes`):
    consistency in texture-space sampling (on its 0/15/35/45° views, sampling only) and texture refinement (the
    paper's sampling views, Tab. 3). ``on_row(row)`` is called as each row is measured (progress)."""
    rows = []
    for name, mesh in meshes:
        gt = ground_truth_texture(mesh, base.texture_size)
        for study, variants in studies:
            for label, changes in variants:
                result = run_pipeline(mesh, replace(base, **changes), gt)
                row = AblationRow(name, study, label, measure(mesh, result, gt))
                rows.append(row)
                if on_row is not None:
                    on_row(row)
    return rows


_COLUMNS = {
    "consistency": (("view disagreement ×100 ↓", lambda m: f"{100 * m.view_disagreement:.2f}"),
                    ("views PSNR dB ↑", lambda m: f"{m.views_psnr:.2f}"),
                    ("painted-texel PSNR dB ↑", lambda m: f"{m.painted_psnr:.2f}"),
                    ("coverage %", lambda m: f"{100 * m.coverage:.1f}")),
    "refinement": (("coverage %", lambda m: f"{100 * m.coverage:.1f}"),
                   ("render PSNR dB ↑", lambda m: f"{m.render_psnr:.2f}"),
                   ("render SSIM ↑", lambda m: f"{m.render_ssim:.3f}"),
                   ("texture PSNR dB ↑", lambda m: f"{m.texture_psnr:.2f}"),
                   ("seam ratio ↓", lambda m: f"{m.seam_ratio:.2f}")),
}


def ablation_table(rows: list[AblationRow]) -> str:
    """Markdown tables (one per study) of :func:`run_ablation` rows."""
    out = []
    for study in dict.fromkeys(r.study for r in rows):
        cols = _COLUMNS[study]
        head = ["mesh", "variant"] + [c for c, _ in cols] + ["time s"]
        lines = [f"**{study}**", "", "| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        for r in rows:
            if r.study == study:
                cells = [r.mesh, r.variant] + [f(r.measures) for _, f in cols] + [f"{r.measures.seconds:.1f}"]
                lines.append("| " + " | ".join(cells) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)
