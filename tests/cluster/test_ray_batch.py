"""``batch --ray``: a batch over two Ray workers on a local cluster (tiny models), the same files as the batch in
this process; workers that die mid-item (an actor killed, a process killed as the OOM killer does); a bad mesh;
a worker that cannot start; Ctrl-C and the rerun."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from batch_outputs import assert_complete, done_records
from PIL import Image

from comfyui_genesistex import cli
from comfyui_genesistex.headless import cluster, runs
from comfyui_genesistex.headless.engine import HostOptions
from comfyui_genesistex.headless.errors import RunError
from comfyui_genesistex.headless.workflows import Overrides

FAST = "genesistex_fast_preview"
QUICK = Overrides(steps=2, view_size=128, texture_size=256)
CPU = HostOptions(cpu=True, threads=1)


def _tree_pss_mb() -> float:
    """Proportional set size of this process and all its descendants (the Ray daemons and workers), in MB."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    total, todo = 0, [os.getpid()]
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        try:
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total / 1024


class _PeakMemory(threading.Thread):
    def __init__(self):
        super().__init__(daemon=True)
        self.peak, self.stop = 0.0, threading.Event()

    def run(self):
        while not self.stop.is_set():
            self.peak = max(self.peak, _tree_pss_mb())
            self.stop.wait(0.5)


def _batch(items, out_dir, comfy_path, workers=2, overrides=QUICK, tiny_models=True):
    """A RayBatch on the tests' cluster (already connected) and the list its log lines go to."""
    logs: list[str] = []
    return cluster.RayBatch(None, comfy_path, FAST, items, overrides, out_dir, tiny_models, workers=workers,
                            host_options=CPU, log=logs.append), logs


def test_two_workers_make_the_files_of_the_batch_in_this_process(ray_cluster, comfy_path, items_csv, tmp_path):
    items = runs.batch_items(None, str(items_csv))
    broken = tmp_path / "meshes" / "broken.obj"
    broken.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")  # a face index out of range: fails in its graph
    items.append(runs.BatchItem(broken.resolve(), "never works"))
    out_dir = tmp_path / "ray"
    memory = _PeakMemory()
    memory.start()
    batch, logs = _batch(items, out_dir, comfy_path)
    report = batch.run()
    memory.stop.set()
    memory.join()
    assert len(report.done) == 4 and [k for k, _ in report.failed] == [items[-1].key], logs
    assert batch.attempts[items[-1].key] == 1  # a graph's failure is recorded once, never retried
    error = (out_dir / items[-1].key / runs.ERROR_FILE).read_text()
    assert "broken.obj" in error and "index" in error.lower() and "Ray worker" in error
    done = assert_complete(out_dir, 4)
    assert {r["worker"] for r in done.values()} <= {w.where for w in batch.workers}
    ready = [line for line in logs if "ready in" in line]
    assert all("models loaded: GTexTestTinyCheckpoint, GTexTestTinyControlNet" in line for line in ready)
    # each worker read its models once, at its start (one may have been still starting when the items ran out)
    assert 1 <= len(ready) <= 2 and len({line.split("]")[0] for line in ready}) == len(ready)
    assert sum(", its models reused" in line for line in logs) == 4  # every item took them from the cache
    assert memory.peak < 8192, f"the test's processes took {memory.peak:.0f} MB"

    # the same items in one process (the CLI's batch, in a process of its own: this one starts no ComfyUI, so the
    # host tests after this folder get theirs): the same files, the same pictures
    local_dir = tmp_path / "local"
    table = tmp_path / "all_items.csv"
    table.write_text(items_csv.read_text() + "meshes/broken.obj,never works,\n")
    env = {k: v for k, v in os.environ.items() if k not in cli.ENV_COMFYUI}
    proc = subprocess.run([sys.executable, "-m", "comfyui_genesistex", "batch", FAST, "--comfyui", str(comfy_path),
                           "--tiny-models", "--cpu", "--threads", "1", "--quiet", "--csv", str(table), "--output",
                           str(local_dir), "--steps", "2", "--view-size", "128", "--texture-size", "256"],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 1 and "4 done, 0 skipped, 1 failed" in proc.stdout, proc.stderr[-3000:]
    mine = done_records(local_dir)
    assert set(mine) == set(done)
    for key, record in done.items():
        rel = sorted(Path(f).relative_to(out_dir) for f in record["files"])
        assert rel == sorted(Path(f).relative_to(local_dir) for f in mine[key]["files"])
        for f in rel:
            if f.suffix == ".png":
                a = np.asarray(Image.open(out_dir / f), dtype=np.float32)
                b = np.asarray(Image.open(local_dir / f), dtype=np.float32)
                assert a.shape == b.shape and np.abs(a - b).mean() < 1.0, f

    # a rerun skips every finished item (one worker runs the failed one again)
    again, _ = _batch(items, out_dir, comfy_path)
    stamps = {p: p.stat().st_mtime_ns for p in out_dir.rglob("*") if p.is_file() and runs.ERROR_FILE not in p.name}
    report = again.run()
    assert len(report.skipped) == 4 and len(report.failed) == 1 and not report.done
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def test_items_of_workers_that_die_finish_on_a_worker(ray_cluster, comfy_path, items_csv, tmp_path):
    """ray.kill of a worker mid-item, then SIGKILL of another worker's process (the OOM killer): Ray restarts them
    and their items are run again on a worker; none lost, none done twice."""
    import ray

    items = runs.batch_items(None, str(items_csv))
    out_dir = tmp_path / "out"
    slow = Overrides(steps=40, view_size=128, texture_size=256)  # a few seconds an item: time to kill one
    batch, logs = _batch(items, out_dir, comfy_path, overrides=slow)
    killed: list[str] = []

    def kill_mid_item():
        for how in ("ray.kill", "SIGKILL"):
            deadline = time.time() + 300
            while time.time() < deadline:
                for w in list(batch.workers):
                    job, (_, fraction) = w.job, w.state
                    # its board line shows the first half of the sampler's steps: the item is well before its end
                    if job is not None and w.where and fraction is not None and fraction < 0.5 and \
                            job.item.key not in killed:
                        killed.append(job.item.key)
                        if how == "ray.kill":
                            ray.kill(w.actor, no_restart=False)
                        else:
                            os.kill(int(w.where.rsplit(" ", 1)[1]), signal.SIGKILL)
                        break
                else:
                    time.sleep(0.05)
                    continue
                break

    killer = threading.Thread(target=kill_mid_item, daemon=True)
    killer.start()
    report = batch.run()
    killer.join(timeout=5)
    assert len(killed) == 2, logs
    assert len(report.done) == 4 and not report.failed, logs
    assert_complete(out_dir, 4)
    for key in killed:
        assert batch.attempts[key] == 2
    assert sum("died during item" in line for line in logs) == 2
    assert sum("ready in" in line for line in logs) >= 2  # at least one start and one restart


def test_a_worker_that_cannot_start_stops_the_batch_before_any_item(ray_cluster, comfy_path, items_csv, tmp_path):
    items = runs.batch_items(None, str(items_csv))
    out_dir = tmp_path / "out"
    batch, logs = _batch(items, out_dir, comfy_path, workers=1, tiny_models=False,
                         overrides=Overrides(checkpoint="no_such_checkpoint.safetensors"))
    with pytest.raises(RunError, match="no_such_checkpoint.safetensors") as info:
        batch.run()
    assert "no Ray worker could run the batch (4 item(s) not run" in str(info.value)
    assert not any(out_dir.iterdir())  # nothing was written for any item
    with pytest.raises(RunError, match="no ComfyUI at /nowhere on this worker"):
        _batch(items, out_dir, "/nowhere", workers=1)[0].run()


def test_ctrl_c_stops_the_workers_and_keeps_finished_items(ray_cluster, comfy_path, items_csv, tmp_path):
    """SIGINT to the CLI's driver once an item is done and another runs: exit 130, finished items kept, no
    .partial; the same batch again finishes the rest and skips the finished ones."""
    out_dir = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k not in cli.ENV_COMFYUI}
    argv = [sys.executable, "-m", "comfyui_genesistex", "batch", FAST, "--ray", ray_cluster, "--ray-workers", "2",
            "--comfyui", str(comfy_path), "--tiny-models", "--cpu", "--threads", "1", "--csv", str(items_csv),
            "--output", str(out_dir), "--steps", "8", "--view-size", "128", "--texture-size", "256"]
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err = []
    try:
        for line in proc.stderr:
            err.append(line)
            if ": done in" in line:
                break
        deadline = time.time() + 120
        while time.time() < deadline and not list(out_dir.glob(f"*{runs.PARTIAL_SUFFIX}")):
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(err) + rest
    assert proc.returncode == 130, text[-3000:]
    assert "stopped: interrupted with" in text and "Traceback" not in text
    assert not list(out_dir.glob(f"*{runs.PARTIAL_SUFFIX}"))
    finished = assert_complete(out_dir, len(done_records(out_dir)))
    assert 1 <= len(finished) < 4

    items = runs.batch_items(None, str(items_csv))
    report = _batch(items, out_dir, comfy_path, overrides=Overrides(steps=2, view_size=128,
                                                                               texture_size=256))[0].run()
    assert {k for k, _ in report.skipped} == set(finished) and len(report.done) == 4 - len(finished)
    assert_complete(out_dir, 4)
