"""The report's real-model mode in the engine: a shipped workflow textures the item, the paper's reference images
come from the same (here tiny random-weight) checkpoint and depth ControlNet, and the item is measured."""

from __future__ import annotations

import json

import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core.evaluation import inception as ginc
from comfyui_genesistex.gtex_core.evaluation import report as erep
from comfyui_genesistex.headless.runs import batch, report
from comfyui_genesistex.headless.workflows import Overrides

#: The report's subject is measuring, not painting: small views and 1 step (the CI budget).
QUICK = Overrides(view_size=128, texture_size=256, steps=1)


def test_models_report_with_reference_images(plugin_host, inputs, mesh_path, tmp_path):
    table = tmp_path / "items.csv"
    broken = tmp_path / "broken.obj"
    broken.write_text("# no faces\nv 0 0 0\n")
    table.write_text(f"mesh,prompt,seed\n{mesh_path('fuze.obj')},a soda bottle,3\n{broken},nothing,\n")
    items = batch.batch_items(None, str(table))
    weights = tmp_path / ginc.WEIGHT_FILE_NAMES[0]
    torch.save(ginc.random_inception(0).state_dict(), weights)
    out = tmp_path / "rep"
    res = report.run_report(items, out, "models", comfy_path=plugin_host.comfy_path,
                            workflow_name="genesistex_fast_preview", overrides=QUICK,
                            tiny_models=True, inception_weights=str(weights))
    (r,) = res["results"]  # the broken mesh failed in the workflow: listed in the report, not measured
    md = res["markdown"].read_text()
    assert "Failed items" in md and items[1].key in md and f"| {items[0].key} |" in md
    d = out / items[0].key
    m = json.loads((d / erep.METRICS_FILE).read_text())
    assert m["mode"] == "models" and m["prompt"] == "a soda bottle"
    ref = erep.load_png(d / "reference.png")
    views = erep.load_png(d / "views.png")
    assert ref.shape == views.shape == (erep.EVAL_SIZE, 5 * erep.EVAL_SIZE, 3)
    # the reference background is white, the foreground the (tiny) model's image
    corner = ref[:8, :8]
    assert float(corner.min()) > 0.99
    assert 0.5 < m["metrics"]["coverage"] <= 1.0 and m["metrics"]["seam_edges"] > 0
    # the fast preview only samples (4 views): coverage is what those cameras see
    assert m["metrics"]["coverage_stages"] == {"sampling": m["metrics"]["coverage"]}
    assert res["dataset"] is not None and res["dataset"]["images"] == 5
    assert (d / batch.DONE_FILE).is_file()  # the batch marker of the texture run
    # the export recorded the painting cameras beside the GLB, and the report read them there
    glb = json.loads((d / batch.DONE_FILE).read_text())["glb"]
    ((stage, cams),) = erep.export_painting_cameras(glb)
    assert stage == "sampling" and len(cams) == 4 and gexport.read_sidecar(glb).texture_size[0] > 0
    # a rerun measures nothing again
    again = report.run_report(items, out, "models", comfy_path=plugin_host.comfy_path,
                              workflow_name="genesistex_fast_preview", overrides=QUICK, tiny_models=True)
    assert again["results"][0].seconds == r.seconds
