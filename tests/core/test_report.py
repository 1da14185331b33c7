"""The report command in oracle mode (no ComfyUI), the ablation and fid commands: files, resumability, errors."""

from __future__ import annotations

import json

import pytest
import torch

from comfyui_genesistex import cli
from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core.evaluation import inception as ginc
from comfyui_genesistex.gtex_core.evaluation import oracle as gev
from comfyui_genesistex.gtex_core.evaluation import report as erep
from comfyui_genesistex.gtex_core.render import cameras as gcam
from comfyui_genesistex.headless.runs import batch, report

SMALL = gev.PipelineConfig(view_size=128, texture_size=128, steps=4)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("inception") / ginc.WEIGHT_FILE_NAMES[0]
    torch.save(ginc.random_inception(0).state_dict(), path)
    return str(path)


@pytest.fixture
def items_csv(tmp_path, mesh_path):
    table = tmp_path / "items.csv"
    table.write_text(f"mesh,prompt,seed\n{mesh_path('fuze.obj')},a soda bottle,1\n"
                     f"{mesh_path('Duck.glb')},a rubber duck,\n")
    return table


def test_oracle_report_files_metrics_and_resume(items_csv, tmp_path, weights):
    items = batch.batch_items(None, str(items_csv))
    out = tmp_path / "rep"
    logs = []
    res = report.run_report(items, out, "oracle", SMALL, inception_weights=weights, log=logs.append)
    assert len(res["results"]) == 2
    for item in items:
        d = out / item.key
        m = json.loads((d / erep.METRICS_FILE).read_text())
        for name in ("turntable", "views", "reference", "texture", "coverage", "seams"):
            assert (d / m["files"][name]).is_file(), name
        assert 0.5 < m["metrics"]["coverage"] <= 1.0 and m["metrics"]["render_psnr"] > 8
        stages = m["metrics"]["coverage_stages"]
        assert list(stages) == ["sampling", "inpainting", "img2img"]
        assert stages["sampling"] < stages["inpainting"] == stages["img2img"] == m["metrics"]["coverage"]
        views = erep.load_png(d / "views.png")
        assert views.shape == (erep.EVAL_SIZE, 5 * erep.EVAL_SIZE, 3)  # front, back, top, both sides
    md = res["markdown"].read_text()
    assert "sampling " in md and " → inpainting " in md
    assert md.count("| fuze-") == 1 and md.count("| Duck-") == 1 and "FID" in md and "coverage %" in md
    assert res["dataset"]["images"] == 10 and res["dataset"]["fid"] >= 0
    assert "<table>" in res["html"].read_text()
    assert any("fuze" in line and "sampling" in line for line in logs)  # progress per stage

    # a rerun skips finished items, keeps their files and writes the report under a new name
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    logs.clear()
    again = report.run_report(items, out, "oracle", SMALL, log=logs.append)
    assert all("skipped" in line for line in logs) and len(logs) == 2 and logs[1].startswith("[##########")
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.png")} == before
    assert again["markdown"].name == "report_2.md" and res["markdown"].is_file()
    assert again["dataset"] is None and "FID/KID not computed: no Inception weights given" in \
        again["markdown"].read_text()


def test_report_reads_the_painting_cameras_the_export_recorded(mesh_path, tmp_path):
    fuze = gloading.load_mesh(mesh_path("fuze.obj"))
    painted = [("sampling", gcam.make_camera_set(gcam.PAPER_SAMPLING, 128, 128, name="sampling")),
               ("inpainting", gcam.make_camera_set([(30, 45), (-20, 200)], 128, 96, "orthographic", name="extra"))]
    res = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "m", sidecar=gexport.sidecar_data((64, 64), painted))
    glb = res.paths[0]
    cams = erep.export_painting_cameras(glb)
    assert [(stage, c.views, c.width, c.height, c.settings) for stage, c in cams] == \
        [(stage, c.views, c.width, c.height, c.settings) for stage, c in painted]
    back = gloading.load_mesh(glb)
    cov, stages = erep.painted_coverage(back, 64, cams)
    expected, expected_stages = erep.painted_coverage(back, 64, painted)
    assert torch.equal(cov, expected) and stages == expected_stages and list(stages) == ["sampling", "inpainting"]
    assert 0 < stages["sampling"] < stages["inpainting"] <= 1
    # a GLB without a sidecar (older exports, other tools) or with no sampling stage recorded: the caller falls back
    plain = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "plain").paths[0]
    assert erep.export_painting_cameras(plain) == []
    none = gexport.export_mesh(fuze, fuze.texture, str(tmp_path), "none", sidecar=gexport.sidecar_data((64, 64)))
    assert erep.export_painting_cameras(none.paths[0]) == []


def test_bad_weights_fail_before_any_item(items_csv, tmp_path):
    items = batch.batch_items(None, str(items_csv))
    with pytest.raises(ginc.InceptionWeightsError, match="weights file not found"):
        report.run_report(items, tmp_path / "rep", "oracle", SMALL, inception_weights=str(tmp_path / "none.pth"))
    assert not any((tmp_path / "rep").iterdir())


def test_report_cli(capsys, items_csv, tmp_path):
    code = cli.main(["report", str(items_csv), "--output", str(tmp_path / "r"), "--view-size", "128",
                     "--texture-size", "128", "--steps", "3", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0 and "report.md" in out and (tmp_path / "r" / "report.html").is_file()
    bad = tmp_path / "bad.csv"
    bad.write_text("file,text\nx,y\n")
    assert cli.main(["report", str(bad), "--output", str(tmp_path / "r2")]) == 2
    assert "the header must name the columns mesh,prompt" in capsys.readouterr().err


def test_ablation_cli_prints_both_studies(capsys, mesh_path):
    code = cli.main(["ablation", str(mesh_path("fuze.obj")), "--view-size", "128", "--texture-size", "128",
                     "--steps", "4"])
    out = capsys.readouterr().out
    assert code == 0
    assert "**consistency**" in out and "**refinement**" in out
    assert out.count("| fuze.obj |") == 8 and "style consistency + dynamic alignment" in out


def test_fid_cli(capsys, tmp_path, weights, monkeypatch):
    for name, scale in (("a", 1.0), ("b", 0.3)):
        d = tmp_path / name
        d.mkdir()
        for k in range(4):
            img = torch.rand(40, 40, 3, generator=torch.Generator().manual_seed(k + (10 if name == "b" else 0)))
            erep.save_png(img * scale, d / f"{k}.png")
    code = cli.main(["fid", str(tmp_path / "a"), str(tmp_path / "b"), "--inception-weights", weights])
    out = capsys.readouterr().out
    assert code == 0 and out.startswith("FID ") and "KID" in out
    assert float(out.split()[1]) > 0
    monkeypatch.delenv(ginc.ENV_WEIGHTS, raising=False)
    assert cli.main(["fid", str(tmp_path / "a"), str(tmp_path / "b")]) == 2
    assert "no Inception weights given" in capsys.readouterr().err
