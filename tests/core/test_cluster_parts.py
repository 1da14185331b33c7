"""The Ray route's parts that need no cluster: what the CLI and the driver refuse before anything starts, the
message without Ray, the worker's own checks at its start, and where it writes an item's mesh."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from comfyui_genesistex import cli
from comfyui_genesistex.headless import cluster, runs
from comfyui_genesistex.headless.cluster import worker as worker_mod
from comfyui_genesistex.headless.engine import HostOptions
from comfyui_genesistex.headless.errors import RunError
from comfyui_genesistex.headless.workflows import Overrides


class TestImportRay:
    def test_without_ray_the_message_says_how_to_install_it(self, monkeypatch):
        monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets when it is not installed
        with pytest.raises(RunError, match=r"pip install 'genesistex\[ray\]'"):
            cluster.import_ray()

    def test_the_cli_says_it_before_any_item(self, monkeypatch, capsys, tmp_path, mesh_path):
        monkeypatch.setitem(sys.modules, "ray", None)
        code = cli.main(["batch", "genesistex_fast_preview", "--ray", "--comfyui", str(tmp_path), "--meshes",
                         str(Path(mesh_path("spot.obj")).parent), "--output", str(tmp_path / "out"), "--quiet"])
        assert code == 2 and "needs Ray" in capsys.readouterr().err
        assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


class TestRayBatchOptions:
    def _batch(self, **kw):
        return cluster.RayBatch(None, "/comfy", "genesistex_fast_preview", [], Overrides(), Path("/tmp/x"), **kw)

    @pytest.mark.parametrize("kw, message", [
        ({"workers": 0}, "--ray-workers must be at least 1"),
        ({"gpus_per_worker": -1}, "--ray-gpus-per-worker must be 0 or more"),
        ({"host_options": HostOptions(cuda_device=1)}, "--cuda-device does not go with --ray"),
    ])
    def test_bad_options_are_refused(self, kw, message):
        with pytest.raises(RunError, match=message):
            self._batch(**kw)

    def test_a_workflow_that_is_not_there_is_named_before_the_cluster_is_touched(self, monkeypatch):
        monkeypatch.setitem(sys.modules, "ray", object())  # any use of Ray would fail the test
        batch = cluster.RayBatch(None, "/comfy", "no_such_workflow", [], Overrides(), Path("/tmp/x"))
        with pytest.raises(RunError, match="workflow not found: no_such_workflow"):
            batch.run()

    def test_the_users_own_workflow_travels_as_text_and_a_shipped_one_by_name(self, tmp_path):
        own = tmp_path / "my flow.json"
        own.write_text('{"1": {"class_type": "GTexLoadMesh", "inputs": {}}}')
        setup = cluster.RayBatch(None, "/comfy", str(own), [], Overrides(), tmp_path)._setup()
        assert setup.workflow_name == "my flow.json" and setup.workflow_text == own.read_text()
        setup = cluster.RayBatch(None, "/comfy", "genesistex_fast_preview", [], Overrides(), tmp_path)._setup()
        assert setup.workflow_name == "genesistex_fast_preview" and setup.workflow_text is None


class TestCliRoutes:
    @pytest.mark.parametrize("extra, message", [
        (["--server", "http://127.0.0.1:1"], "--ray and --server are two routes"),
        ([], "--ray needs --comfyui PATH"),
    ])
    def test_refused(self, extra, message, monkeypatch, capsys, tmp_path, mesh_path):
        for var in cli.ENV_COMFYUI:
            monkeypatch.delenv(var, raising=False)
        code = cli.main(["batch", "genesistex_fast_preview", "--ray", *extra, "--meshes",
                         str(Path(mesh_path("spot.obj")).parent), "--output", str(tmp_path / "out"), "--quiet"])
        assert code == 2 and message in capsys.readouterr().err


def _setup(tmp_path, **kw) -> cluster.WorkerSetup:
    values = {"comfy_path": str(tmp_path / "comfy"), "workflow_name": "genesistex_fast_preview",
              "workflow_text": None, "overrides": Overrides(), "output_dir": str(tmp_path / "out")}
    values.update(kw)
    return cluster.WorkerSetup(**values)


class TestWorkerStart:
    def test_an_output_folder_this_worker_does_not_have_is_its_problem(self, tmp_path):
        w = cluster.TextureWorker(_setup(tmp_path))
        info = w.describe()
        assert "is not a writable folder on this worker" in info["problem"] and "shares at the same path" in \
            info["problem"]
        record = w.run_item(runs.BatchItem(tmp_path / "m.obj"), 1, 1, cluster.MeshData("d", ()))
        assert record["status"] == "failed" and record["why"] == info["problem"]

    def test_no_comfyui_on_this_worker_is_its_problem(self, tmp_path):
        (tmp_path / "out").mkdir()
        info = cluster.TextureWorker(_setup(tmp_path)).describe()
        assert f"no ComfyUI at {tmp_path / 'comfy'} on this worker" in info["problem"]


class _Host:
    def __init__(self, input_dir):
        self.input_dir = str(input_dir)


class TestWriteMesh:
    def _worker(self, tmp_path):
        w = object.__new__(cluster.TextureWorker)
        w.host = _Host(tmp_path / "input")
        return w

    def test_the_mesh_and_its_companions_go_into_their_content_folder(self, tmp_path):
        data = cluster.MeshData("0123abcd", (("m.obj", b"v 0 0 0\n"), ("tex/a b.png", b"png")))
        path = self._worker(tmp_path)._write_mesh(data)
        folder = tmp_path / "input" / worker_mod.RAY_MESHES / "0123abcd"
        assert path == folder / "m.obj" and path.read_bytes() == b"v 0 0 0\n"
        assert (folder / "tex" / "a b.png").read_bytes() == b"png"
        assert data.size == len(b"v 0 0 0\n") + 3

    @pytest.mark.parametrize("name", ["../escape.obj", "ABSOLUTE", "a/../../b.obj", "."])
    def test_a_name_that_leaves_the_folder_is_refused_before_anything_is_written(self, tmp_path, name):
        name = str(tmp_path / "outside.obj") if name == "ABSOLUTE" else name
        data = cluster.MeshData("0123abcd", (("m.obj", b"v"), (name, b"x")))
        with pytest.raises(RunError, match="leaves its folder; nothing written"):
            self._worker(tmp_path)._write_mesh(data)
        written = [p for p in tmp_path.rglob("*") if p.is_file()]
        assert written == []  # not even the good name before it

    def test_a_file_written_before_is_reused_and_a_changed_one_replaced(self, tmp_path):
        w = self._worker(tmp_path)
        path = w._write_mesh(cluster.MeshData("ab", (("m.obj", b"v 1 2 3\n"),)))
        path.write_bytes(b"v 1 2 4\n")  # same size: taken as the same content (the folder is content-addressed)
        assert w._write_mesh(cluster.MeshData("ab", (("m.obj", b"v 1 2 3\n"),))).read_bytes() == b"v 1 2 4\n"
        assert w._write_mesh(cluster.MeshData("ab", (("m.obj", b"v 10 20 30\n"),))).read_bytes() == b"v 10 20 30\n"
        assert [p.name for p in path.parent.iterdir()] == ["m.obj"]  # no temporary file left

    def test_a_digest_from_outside_is_reduced_to_a_safe_name(self, tmp_path):
        path = self._worker(tmp_path)._write_mesh(cluster.MeshData("../../x", (("m.obj", b"v"),)))
        assert path.parent == tmp_path / "input" / worker_mod.RAY_MESHES / "x"
