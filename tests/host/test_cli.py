"""The command line (python -m comfyui_genesistex ...): run, batch and demo against the test host, in process,
plus the error paths a user meets first (no ComfyUI, missing model files, bad workflow files)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from comfyui_genesistex import cli
from comfyui_genesistex.headless import runs
from comfyui_genesistex.headless.runs import batch, staging
from comfyui_genesistex.headless.workflows import Overrides, files, overrides

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host

FAST = "genesistex_fast_preview"
#: Sizes for runs whose subject is the command line (files, exit codes, resumes), not the painting.
SMALL = ("--view-size", "128", "--texture-size", "256", "--steps", "1")


@pytest.fixture
def comfy(plugin_host):
    return str(plugin_host.comfy_path)


def _main(capsys, *argv):
    argv = list(argv)
    if argv and argv[0] in ("run", "batch", "demo", "report"):
        argv.append("--cpu")  # tests ask for the CPU; the CLI's default is ComfyUI's device choice
    code = cli.main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


class TestErrors:
    def test_no_comfyui_given(self, capsys, monkeypatch):
        for var in cli.ENV_COMFYUI:
            monkeypatch.delenv(var, raising=False)
        code, _, err = _main(capsys, "run", FAST)
        assert code == 2 and "--comfyui" in err and "COMFYUI_PATH" in err

    def test_not_a_comfyui_folder(self, capsys, tmp_path):
        code, _, err = _main(capsys, "run", FAST, "--comfyui", str(tmp_path))
        assert code == 2 and f"no ComfyUI at {tmp_path}" in err and "main.py" in err

    def test_process_exit_code_without_comfyui(self, tmp_path):
        env = {k: v for k, v in os.environ.items() if k not in cli.ENV_COMFYUI}
        proc = subprocess.run([sys.executable, "-m", "comfyui_genesistex", "run", FAST, "--comfyui", str(tmp_path)],
                              capture_output=True, text=True, env=env, timeout=120)
        assert proc.returncode == 2 and "no ComfyUI at" in proc.stderr

    def test_unknown_workflow_lists_the_shipped_ones(self, capsys, comfy):
        code, _, err = _main(capsys, "run", "no_such_workflow", "--comfyui", comfy)
        assert code == 2 and "workflow not found" in err and FAST in err

    def test_missing_model_files_list_what_is_available(self, capsys, comfy, inputs):
        code, _, err = _main(capsys, "run", FAST, "--comfyui", comfy)
        assert code == 2
        assert "v1-5-pruned-emaonly-fp16.safetensors" in err and "control_v11f1p_sd15_depth_fp16.safetensors" in err
        assert "available: none" in err and "--checkpoint" in err

    def test_bad_workflow_files(self, capsys, comfy, tmp_path):
        broken = tmp_path / "broken.json"
        broken.write_text("{ not json")
        code, _, err = _main(capsys, "run", str(broken), "--comfyui", comfy)
        assert code == 2 and "not valid JSON" in err

        foreign = tmp_path / "foreign.json"
        foreign.write_text(json.dumps({"1": {"class_type": "SomePackNode", "inputs": {}}}))
        code, _, err = _main(capsys, "run", str(foreign), "--comfyui", comfy)
        assert code == 2 and "SomePackNode" in err and "not installed" in err

        ui = json.loads((files.WORKFLOWS_DIR / f"{FAST}.json").read_text())
        next(n for n in ui["nodes"] if n["type"] == "GTexTextureSpaceSampler")["widgets_values"] = [1, 2]
        stale = tmp_path / "stale.json"
        stale.write_text(json.dumps(ui))
        code, _, err = _main(capsys, "run", str(stale), "--comfyui", comfy, "--tiny-models")
        assert code == 2 and "GTexTextureSpaceSampler" in err and "widgets_values has 2 values" in err

    def test_override_without_a_target(self, capsys, comfy, tmp_path):
        prompt = {"1": {"class_type": "GTexCameraSet", "inputs": {
            "preset": "paper_sampling", "elevations": "0", "azimuths": "0", "projection": "perspective",
            "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1, "width": 64, "height": 64}}}
        path = tmp_path / "cams.api.json"
        path.write_text(json.dumps(prompt))
        code, _, err = _main(capsys, "run", str(path), "--comfyui", comfy, "--prompt", "x")
        assert code == 2 and "--prompt given" in err

    @pytest.mark.parametrize("command", ["run", "batch"])
    def test_output_that_is_a_file(self, capsys, comfy, tmp_path, mesh_path, command):
        existing = tmp_path / "result.glb"
        existing.write_bytes(b"keep me")
        code, _, err = _main(capsys, command, FAST, "--comfyui", comfy, "--tiny-models",
                             *(("--mesh",) if command == "run" else ("--meshes",)),
                             mesh_path("fuze.obj") if command == "run" else os.path.dirname(mesh_path("fuze.obj")),
                             "--output", str(existing))
        assert code == 2 and f"--output {existing} is a file, not a folder" in err
        assert "Traceback" not in err and existing.read_bytes() == b"keep me"

    def test_missing_mesh(self, capsys, comfy, tmp_path):
        code, _, err = _main(capsys, "run", FAST, "--comfyui", comfy, "--tiny-models", "--mesh",
                             str(tmp_path / "nope.obj"))
        assert code == 2 and "mesh file not found" in err

    def test_a_file_that_is_not_a_mesh_is_one_error_line(self, comfy, tmp_path):
        """The core's MeshError reaches the user as its own message and exit code 2: no traceback, neither from
        the CLI nor from the engine's log of the failing node."""
        bad = tmp_path / "not_a_mesh.obj"
        bad.write_text(f"this is a text file named .obj ({uuid.uuid4().hex}), not a mesh\n")
        staged_dir = Path(comfy) / "input" / staging.STAGED_MESHES
        before = set(staged_dir.iterdir()) if staged_dir.is_dir() else set()
        env = {k: v for k, v in os.environ.items() if k not in cli.ENV_COMFYUI}
        try:
            proc = subprocess.run([sys.executable, "-m", "comfyui_genesistex", "run", FAST, "--comfyui", comfy,
                                   "--tiny-models", "--cpu", "--threads", "1", "--quiet", "--mesh", str(bad),
                                   "--output", str(tmp_path / "out")],
                                  capture_output=True, text=True, env=env, timeout=300)
        finally:  # the run copied the file into the installation's input folder: remove that copy
            for d in (set(staged_dir.iterdir()) if staged_dir.is_dir() else set()) - before:
                shutil.rmtree(d)
        assert proc.returncode == 2, proc.stderr[-3000:]
        assert "Traceback" not in proc.stderr and '  File "' not in proc.stderr, proc.stderr[-3000:]
        errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1, proc.stderr[-3000:]
        assert "GTexLoadMesh" in errors[0] and "MeshError: not_a_mesh.obj" in errors[0]
        assert "no triangles" in errors[0]  # the core's message, whole
        assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*.glb"))


def test_run_with_overrides_writes_only_under_output(capsys, comfy, plugin_host, inputs, mesh_path, tmp_path):
    out_dir = tmp_path / "out"
    code, out, err = _main(capsys, "run", FAST, "--comfyui", comfy, "--tiny-models",
                           "--mesh", str(mesh_path("fuze.obj")), "--prompt", "a bottle of fuze tea",
                           "--negative", "dark", "--seed", "7", "--output", str(out_dir), *SMALL)
    assert code == 0, err
    written = out.split()
    glbs = [w for w in written if w.endswith(".glb")]
    assert len(glbs) == 1 and glbs[0].startswith(str(out_dir)) and os.path.isfile(glbs[0])
    assert all(w.startswith(str(out_dir)) for w in written)
    assert "[" in err and "Texture-space sampler" in err  # the progress lines name the nodes
    # the OBJ was copied into the input folder with its MTL and texture; the source is untouched
    staged = list((plugin_host.input_dir / staging.STAGED_MESHES).glob("*/fuze.obj"))
    assert len(staged) == 1
    assert {p.name for p in staged[0].parent.iterdir()} == {"fuze.obj", "fuze.obj.mtl", "fuze uv.jpg"}
    # the overrides reached the graph
    prompt = runs.prepare(plugin_host, FAST, Overrides(prompt="a bottle of fuze tea", seed=7),
                          mesh_path("fuze.obj"), tiny_models=True)
    texts = [n["inputs"]["text"] for n in prompt.values() if n["class_type"] in overrides.TEXT_ENCODERS]
    assert "GTexViewPrompts" in {n["class_type"] for n in prompt.values()}  # the positive prompt is per view
    assert "a bottle of fuze tea" in texts
    assert all(n["inputs"]["seed"] == 7 for n in prompt.values() if n["class_type"] == "GTexTextureSpaceSampler")
    loads = [n["inputs"]["mesh_file"] for n in prompt.values() if n["class_type"] == "GTexLoadMesh"]
    assert loads == [staged[0].relative_to(plugin_host.input_dir).as_posix()]

    # a second run never overwrites the first
    before = {p: p.stat().st_mtime_ns for p in out_dir.rglob("*") if p.is_file()}
    code, out2, err = _main(capsys, "run", FAST, "--comfyui", comfy, "--tiny-models", "--mesh",
                            str(mesh_path("fuze.obj")), "--seed", "8", "--output", str(out_dir), *SMALL)
    assert code == 0, err
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert [w for w in out2.split() if w.endswith(".glb")] != glbs


def test_batch_skips_finished_items_and_keeps_going_after_a_failure(capsys, comfy, inputs, mesh_path, tmp_path):
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(mesh_path("spot.obj"), meshes / "spot.obj")
    (meshes / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")  # face index out of range
    table = tmp_path / "items.csv"
    with open(table, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mesh", "prompt", "seed"])
        w.writerow(["meshes/spot.obj", "a spotted cow", "3"])
        w.writerow(["meshes/broken.obj", "never works", ""])
    out_dir = tmp_path / "batch"
    code, out, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--tiny-models", "--csv", str(table),
                           "--output", str(out_dir), *SMALL)
    assert code == 1, err  # one item failed
    assert "1 done, 0 skipped, 1 failed" in out
    done = list(out_dir.glob(f"*/{batch.DONE_FILE}"))
    assert len(done) == 1
    record = json.loads(done[0].read_text())
    assert record["prompt"] == "a spotted cow" and os.path.isfile(record["glb"])
    error = next(out_dir.glob(f"broken-*/{batch.ERROR_FILE}")).read_text()
    assert "broken.obj" in error and "index" in error.lower()
    finished = {p: p.stat().st_mtime_ns for p in done[0].parent.rglob("*") if p.is_file()}

    code, out, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--tiny-models", "--csv", str(table),
                           "--output", str(out_dir), *SMALL)
    assert code == 1 and "0 done, 1 skipped, 1 failed" in out
    assert {p: p.stat().st_mtime_ns for p in finished} == finished  # nothing finished was touched


def test_batch_input_errors(capsys, comfy, tmp_path):
    table = tmp_path / "items.csv"
    table.write_text("file,text\nx.obj,hello\n")
    code, _, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--csv", str(table), "--output",
                         str(tmp_path / "o"))
    assert code == 2 and "mesh,prompt" in err
    code, _, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--meshes", str(tmp_path), "--output",
                         str(tmp_path / "o"))
    assert code == 2 and "no mesh files" in err
    code, _, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--meshes", str(tmp_path))
    assert code == 2 and "--output" in err


def test_demo_writes_glb_and_turntable(capsys, comfy, tmp_path):
    from PIL import Image

    code, out, err = _main(capsys, "demo", "--comfyui", comfy, "--workflow", FAST, "--output", str(tmp_path / "demo"))
    assert code == 0, err
    paths = dict(line.split(":", 1) for line in out.splitlines() if line.split(":", 1)[0] in
                 ("glb", "turntable", "texture"))
    glb, strip = paths["glb"].strip(), paths["turntable"].strip()
    assert os.path.isfile(glb) and glb.startswith(str(tmp_path / "demo"))
    assert Image.open(strip).size == (8 * 256, 256)
    assert "tiny random-weight models" in out and "real checkpoints" in out and "run genesistex_paper_sd15" in out



def _press_ctrl_c_after_export(monkeypatch, plugin_host, on_call=1):
    """Make the ``on_call``-th GTexExportGLB run press the host's interrupt (what the CLI's Ctrl-C does) once it
    has written its GLB: the run stops at the next node, with a file of it already on disk."""
    from . import harness

    cls = harness.plugin_module(plugin_host, "nodes.export_nodes").GTexExportGLB
    original = getattr(cls, cls.FUNCTION)
    calls = []

    def export_then_interrupt(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        calls.append(1)
        if len(calls) == on_call:
            plugin_host.model_management.interrupt_current_processing(True)
        return out

    monkeypatch.setattr(cls, cls.FUNCTION, export_then_interrupt)
    return calls


def test_ctrl_c_in_a_run_keeps_nothing_of_it(capsys, comfy, plugin_host, inputs, mesh_path, tmp_path, monkeypatch):
    """The interrupted run's GLB (written before Ctrl-C) is removed; the exit code is 130; the next run works."""
    _press_ctrl_c_after_export(monkeypatch, plugin_host)
    out_dir = tmp_path / "out"
    code, out, err = _main(capsys, "run", FAST, "--comfyui", comfy, "--tiny-models", "--mesh",
                           str(mesh_path("fuze.obj")), "--output", str(out_dir), *SMALL)
    assert code == 130, err
    assert "stopped: interrupted in" in err and "removed what it had written" in err and ".glb" in err
    assert not [p for p in out_dir.rglob("*") if p.is_file()]
    monkeypatch.undo()
    code, out, err = _main(capsys, "run", FAST, "--comfyui", comfy, "--tiny-models", "--mesh",
                           str(mesh_path("fuze.obj")), "--output", str(out_dir), *SMALL)
    assert code == 0, err  # the interrupt flag did not outlive the stopped run


def test_ctrl_c_in_a_batch_leaves_no_orphan_when_it_resumes(capsys, comfy, plugin_host, inputs, mesh_path, tmp_path,
                                                            monkeypatch):
    """Stopped in item 2 after its GLB was written: item 1 is kept, item 2 leaves nothing; the rerun skips item 1
    and item 2's folder then holds exactly one GLB (a resumed batch used to leave the first attempt's beside it)."""
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for name in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg"):
        shutil.copy(mesh_path(name), meshes / name)
    shutil.copy(mesh_path("ico4uv.obj"), meshes / "ico4uv.obj")
    out_dir = tmp_path / "batch"
    _press_ctrl_c_after_export(monkeypatch, plugin_host, on_call=2)
    code, out, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--tiny-models", "--meshes", str(meshes),
                           "--output", str(out_dir), *SMALL)
    assert code == 130, err
    assert "item 2 of 2" in err and "its unfinished folder was removed" in err and "1 item(s) finished" in err
    folders = sorted(p.name for p in out_dir.iterdir())
    assert len(folders) == 1 and folders[0].startswith("fuze-"), (folders, [str(p) for p in out_dir.rglob("*")])
    assert (out_dir / folders[0] / batch.DONE_FILE).is_file()

    monkeypatch.undo()
    stray = out_dir / (folders[0].replace("fuze", "ico4uv", 1) + batch.PARTIAL_SUFFIX)
    code, out, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--tiny-models", "--meshes", str(meshes),
                           "--output", str(out_dir), *SMALL)
    assert code == 0, err
    assert "1 done, 1 skipped, 0 failed" in out
    assert not list(out_dir.glob(f"*{batch.PARTIAL_SUFFIX}")) and not stray.exists()
    ico = next(out_dir.glob("ico4uv-*"))
    assert len(list(ico.rglob("*.glb"))) == 1
    record = json.loads((ico / batch.DONE_FILE).read_text())
    assert Path(record["glb"]).is_file() and Path(record["glb"]).is_relative_to(ico)


def test_a_stale_partial_folder_is_removed_and_an_error_folder_replaced(capsys, comfy, inputs, mesh_path, tmp_path):
    """What a killed batch (second Ctrl-C, a crash) left in ``<key>.partial`` never reaches the item's folder; an
    earlier failure's error file goes when the item succeeds."""
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    shutil.copy(mesh_path("ico4uv.obj"), meshes / "ico4uv.obj")
    (item,) = batch.batch_items(str(meshes), None)
    out_dir = tmp_path / "batch"
    partial = out_dir / f"{item.key}{batch.PARTIAL_SUFFIX}" / "GenesisTex"
    partial.mkdir(parents=True)
    (partial / "genesistex_fast_preview_00001_.glb").write_bytes(b"half a GLB")
    (out_dir / item.key).mkdir()
    (out_dir / item.key / batch.ERROR_FILE).write_text("failed last time\n")
    code, out, err = _main(capsys, "batch", FAST, "--comfyui", comfy, "--tiny-models", "--meshes", str(meshes),
                           "--output", str(out_dir), "--texture-size", "128", "--steps", "1")
    assert code == 0, err
    from PIL import Image

    (png,) = (out_dir / item.key).rglob("*.png")  # batch-wide overrides reach every item (they were dropped)
    assert Image.open(png).size == (128, 128)
    assert sorted(p.name for p in out_dir.iterdir()) == [item.key]
    files = {p.name for p in (out_dir / item.key).rglob("*") if p.is_file()}
    assert batch.ERROR_FILE not in files and batch.DONE_FILE in files
    glbs = list((out_dir / item.key).rglob("*.glb"))
    assert len(glbs) == 1 and glbs[0].read_bytes()[:4] == b"glTF"


def test_ctrl_c_reaches_the_cli_process(comfy, inputs, mesh_path, tmp_path):
    """The real key press: SIGINT to ``python -m comfyui_genesistex run`` while it samples stops it at the next
    step with exit code 130 and no GLB, and says how to stop at once."""
    import signal
    import time

    env = {k: v for k, v in os.environ.items() if k not in cli.ENV_COMFYUI}
    out_dir = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "comfyui_genesistex", "run", FAST, "--comfyui", comfy,
                             "--tiny-models", "--cpu", "--threads", "1", "--mesh", str(mesh_path("ico4uv.obj")),
                             "--steps", "200", "--output", str(out_dir)],
                            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    err_lines = []
    deadline = time.time() + 300
    try:
        for line in proc.stderr:  # progress lines name the node that runs
            err_lines.append(line)
            if "Texture-space sampler" in line or time.time() > deadline:
                break
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=300)[1]
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(err_lines) + (rest or "")
    assert proc.returncode == 130, err[-3000:]
    assert "stopping at the next step (Ctrl-C again stops at once)" in err
    assert "stopped: interrupted in GTexTextureSpaceSampler" in err, err[-3000:]
    assert "Traceback" not in err
    assert not out_dir.exists() or not list(out_dir.rglob("*.glb"))
