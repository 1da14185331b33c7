"""``batch --ray [ADDRESS]``: the items of a batch on a Ray cluster, one worker actor per GPU (:mod:`.worker`).

The driver (this process) connects to the cluster (``auto``, an address, or a new local cluster), makes the
workers (``num_gpus`` each, restarted by Ray up to :data:`MAX_WORKER_RESTARTS` times when their process dies), and
hands the items out one at a time to whichever worker is free (``ray.wait``). An item's mesh and its companions go
as data through the object store (at most :data:`MAX_MESH_BYTES`), the worker writes the item into ``--output`` on
the shared storage with the same item layer as the other routes (:mod:`..runs.items`), and only the item's record
comes back. A worker problem found at its start (no ComfyUI, a missing model file, the output folder not shared)
drops that worker with its reason; when no worker is left, the batch stops and says why.

Faults: an item whose worker died under it (OOM, a lost node, a killed actor) goes back to the queue for any worker,
at most :data:`~..runs.items.MAX_ITEM_FAULTS` times; an item that fails in its graph (a bad mesh) is recorded and not
retried. Ctrl-C ends the workers (what they ran is incomplete), removes the unfinished items' ``.partial`` folders
and keeps everything finished; the same command again goes on. The board shows each worker's item, node and step.
"""

from __future__ import annotations

import collections
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..engine import HostOptions
from ..errors import RunError, RunInterrupted
from ..runs import (
    DONE_FILE,
    MAX_ITEM_FAULTS,
    BatchItem,
    BatchReport,
    drop_unfinished,
    mesh_files,
    pending_items,
    record_failure,
)
from ..workflows import Overrides
from ..workflows.files import WORKFLOWS_DIR, resolve_workflow
from .worker import MeshData, TextureWorker, WorkerSetup

__all__ = ["MAX_MESH_BYTES", "MAX_WORKER_RESTARTS", "RayBatch", "import_ray"]

#: How often Ray restarts a worker whose process died before the worker is given up.
MAX_WORKER_RESTARTS = 3
#: The most bytes of mesh and companions one item sends through the object store.
MAX_MESH_BYTES = 512 * 2**20
#: Seconds between two looks at a busy worker's progress (the board).
PROGRESS_SECONDS = 0.5
#: Seconds the driver waits for Ray at a time (a Ctrl-C is seen between two waits).
WAIT_SECONDS = 0.2


def import_ray():
    """The ``ray`` module, or a RunError that says how to install it."""
    try:
        import ray
    except ImportError:
        raise RunError("batch --ray needs Ray, an optional extra: pip install 'genesistex[ray]' (or pip install "
                       "ray) here and in the workers' environment") from None
    return ray


@dataclass
class _Job:
    item: BatchItem
    index: int
    faults: int = 0
    data: Any = None  # the mesh's ObjectRef while the item runs


@dataclass
class _Worker:
    name: str
    actor: Any
    where: str = ""
    job: _Job | None = None
    run_ref: Any = None  # run_item
    ready: bool = False  # started and told no problem: it may be given items
    ready_ref: Any = None  # describe, while the worker starts (or restarts)
    ask_again_at: float = 0.0  # a restarting actor answers "unavailable" until it is back: ask again then
    progress_ref: Any = None
    progress_at: float = 0.0
    state: tuple[str, float | None] = ("starting (loading models)", None)
    gone: bool = False


class RayBatch:
    """The driver of one batch on Ray (see the module's text)."""

    def __init__(self, address: str | None, comfy_path: str | Path, workflow_name: str, items: list[BatchItem],
                 overrides: Overrides, output_dir: Path, tiny_models: bool = False, workers: int | None = None,
                 gpus_per_worker: float = 1.0, host_options: HostOptions | None = None, log=None, board=None,
                 worker_class: type = TextureWorker):
        if workers is not None and workers < 1:
            raise RunError(f"--ray-workers must be at least 1, got {workers}")
        if gpus_per_worker < 0:
            raise RunError(f"--ray-gpus-per-worker must be 0 or more, got {gpus_per_worker}")
        if host_options is not None and host_options.cuda_device is not None:
            raise RunError("--cuda-device does not go with --ray: Ray gives each worker its own GPU "
                           "(--ray-gpus-per-worker)")
        self.address, self.items, self.overrides = address, items, overrides
        self.comfy_path, self.workflow_name, self.tiny_models = str(comfy_path), workflow_name, tiny_models
        self.output_dir = Path(output_dir).resolve()
        self.n_workers, self.gpus_per_worker, self.host_options = workers, gpus_per_worker, host_options
        self.worker_class, self.board = worker_class, board
        self.log = log or (board.log if board is not None else (lambda text: sys.stderr.write(text + "\n")))
        self.report = BatchReport()
        self.served: dict[str, str] = {}  # item key -> the worker that finished it
        self.attempts: collections.Counter = collections.Counter()  # item key -> times handed to a worker
        self.workers: list[_Worker] = []
        # seconds from run()'s start: each worker's readiness and the first finished item (the benchmark's figures)
        self.ready_seconds: list[float] = []
        self.first_done_seconds: float | None = None
        self._t0 = time.perf_counter()

    # -- set-up
    def _setup(self) -> WorkerSetup:
        path = resolve_workflow(self.workflow_name)
        if path.resolve().parent == WORKFLOWS_DIR.resolve():  # shipped: every worker has it, by name
            return WorkerSetup(self.comfy_path, path.stem, None, self.overrides, str(self.output_dir),
                               self.tiny_models, self.host_options)
        try:  # the user's own file goes to the workers as text (it need not be on their storage)
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise RunError(f"{path}: cannot read the workflow file: {exc}") from None
        return WorkerSetup(self.comfy_path, path.name, text, self.overrides, str(self.output_dir),
                           self.tiny_models, self.host_options)

    def _connect(self, ray) -> bool:
        """Connect to the cluster; True when this call connected (and the batch disconnects at its end)."""
        if ray.is_initialized():  # a script or test that connected already
            return False
        where = self.address or "a new local cluster"
        try:
            ray.init(address=self.address or None, log_to_driver=False, logging_level="WARNING")
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise RunError(f"--ray: could not connect to {where}: {exc}") from None
        return True

    def _worker_count(self, ray, n_items: int, local: bool) -> int:
        gpus = float(ray.cluster_resources().get("GPU", 0))
        if self.n_workers is not None:
            wanted = self.n_workers * self.gpus_per_worker
            if wanted > gpus and local:  # a cluster of this machine alone grows no GPUs: its workers would wait
                raise RunError(f"{self.n_workers} worker(s) of {self.gpus_per_worker:g} GPU need {wanted:g} GPUs; "
                               f"this machine's Ray has {gpus:g}: run on its CPUs with --ray-gpus-per-worker 0 "
                               "--cpu, or on a cluster with GPUs (--ray ADDRESS)")
            if wanted > gpus:
                self.log(f"waiting for {wanted:g} GPUs: the cluster has {gpus:g} now (an autoscaler may add "
                         "nodes; Ctrl-C stops)")
            return min(self.n_workers, n_items)
        if self.gpus_per_worker == 0:
            raise RunError("--ray-gpus-per-worker 0 runs the workers without GPUs: say how many with "
                           "--ray-workers N")
        n = int(gpus // self.gpus_per_worker)
        if n < 1:
            raise RunError(f"the Ray cluster has {gpus:g} GPUs, fewer than one worker's "
                           f"{self.gpus_per_worker:g} (--ray-gpus-per-worker); add GPU nodes, or run on CPUs with "
                           "--ray-gpus-per-worker 0 --ray-workers N --cpu")
        return min(n, n_items)

    # -- the batch
    def run(self) -> BatchReport:
        ray = import_ray()
        self._t0 = time.perf_counter()
        setup = self._setup()  # a bad workflow path fails here, before the cluster is touched
        self.output_dir.mkdir(parents=True, exist_ok=True)
        queue = collections.deque(_Job(item, k) for k, item in pending_items(self.items, self.output_dir,
                                                                             self.report))
        if not queue:
            return self.report
        connected = self._connect(ray)
        try:
            n = self._worker_count(ray, len(queue), local=connected and not self.address)
            actor_class = ray.remote(self.worker_class).options(
                num_gpus=self.gpus_per_worker, max_restarts=MAX_WORKER_RESTARTS, max_task_retries=0,
                max_concurrency=2)  # progress is answered while run_item runs
            for k in range(n):
                actor = actor_class.remote(setup)
                self.workers.append(_Worker(f"worker {k + 1}", actor, ready_ref=actor.describe.remote()))
            self.log(f"{n} Ray worker(s) starting ({self.gpus_per_worker:g} GPU each) for {len(queue)} item(s)")
            try:
                self._dispatch(ray, queue)
            except KeyboardInterrupt:
                self._cancel(ray)
                raise RunInterrupted(f"interrupted with {len(self.report.done)} item(s) of this batch finished "
                                     "(kept); the running items were stopped with their workers; run the same "
                                     "command again to go on") from None
            return self.report
        finally:
            for w in self.workers:
                ray.kill(w.actor, no_restart=True)
            if self.board is not None:
                self.board.close()
            if connected:
                ray.shutdown()

    def _dispatch(self, ray, queue: collections.deque) -> None:
        problems: list[str] = []
        while True:
            now = time.perf_counter()
            for w in self.workers:
                if w.gone:
                    continue
                if w.ready and w.job is None and queue:
                    self._hand_out(ray, w, queue.popleft())
                elif not w.ready and w.ready_ref is None and now >= w.ask_again_at:
                    w.ready_ref = w.actor.describe.remote()
            live = [w for w in self.workers if not w.gone]
            if not live:
                if queue:
                    why = "; ".join(problems) or "every worker died"
                    raise RunError(f"no Ray worker could run the batch ({len(queue)} item(s) not run, kept for a "
                                   f"rerun): {why}")
                return
            if not queue and all(w.job is None for w in live):
                return
            refs = {}
            for w in live:
                for ref in (w.run_ref, w.ready_ref, w.progress_ref):
                    if ref is not None:
                        refs[ref] = w
            if not refs:  # every worker is between two looks at its restart
                time.sleep(WAIT_SECONDS)
                continue
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=WAIT_SECONDS)
            if ready:
                ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=0)
            for ref in ready:
                w = refs[ref]
                if ref is w.ready_ref:
                    self._started(ray, w, problems)
                elif ref is w.run_ref:
                    self._item_over(ray, w, queue)
                elif ref is w.progress_ref:
                    w.progress_ref = None
                    try:
                        w.state = tuple(ray.get(ref))
                    except Exception:  # noqa: BLE001 - a dying worker's answer: its item's ref tells the fault
                        pass
            now = time.perf_counter()
            for w in live:
                if w.job is not None and w.progress_ref is None and now - w.progress_at >= PROGRESS_SECONDS:
                    w.progress_at, w.progress_ref = now, w.actor.progress.remote()
            self._show()

    def _hand_out(self, ray, w: _Worker, job: _Job) -> None:
        if self._finished_anyway(job, w):  # a run Ray had called lost finished it after all
            return
        try:
            digest, files = mesh_files(job.item.mesh)
            size = sum(f.stat().st_size for f in files)
            if size > MAX_MESH_BYTES:
                raise RunError(f"{job.item.mesh.name} and its companions are {size / 2**20:.0f} MB, more than the "
                               f"{MAX_MESH_BYTES / 2**20:.0f} MB an item may send to a Ray worker")
            data = MeshData(digest, tuple((f.relative_to(job.item.mesh.resolve().parent).as_posix(), f.read_bytes())
                                          for f in files))
        except (RunError, OSError) as exc:
            self._failed(job, str(exc))
            return
        try:
            job.data = ray.put(data)
        except ray.exceptions.RayError as exc:  # the object store cannot take it (full, or the cluster is gone)
            self._failed(job, f"could not send the mesh to the workers: {_first_line(exc)}")
            return
        w.job, w.state = job, (f"item {job.index}/{len(self.items)} {job.item.key}: handed out", None)
        self.attempts[job.item.key] += 1
        w.run_ref = w.actor.run_item.remote(job.item, job.index, len(self.items), job.data)

    def _started(self, ray, w: _Worker, problems: list[str]) -> None:
        ref, w.ready_ref = w.ready_ref, None
        try:
            info = ray.get(ref)
        except ray.exceptions.ActorUnavailableError:  # restarting: not gone
            w.ask_again_at = time.perf_counter() + 0.5
            return
        except ray.exceptions.RayError as exc:
            w.gone = True
            problems.append(f"{w.name}: {_first_line(exc)}")
            self.log(f"[{w.name}] could not start: {_first_line(exc)}")
            return
        w.where = info["where"]
        if info["problem"]:
            w.gone = True
            problems.append(f"{w.name} ({w.where}): {info['problem']}")
            self.log(f"[{w.name} {w.where}] cannot run the batch: {info['problem']}")
            return
        w.state, w.ready = ("idle", None), True
        self.ready_seconds.append(time.perf_counter() - self._t0)
        gpus = f", GPU {','.join(info['gpus'])}" if info["gpus"] else ""
        self.log(f"[{w.name} {w.where}{gpus}] ready in {info['load_seconds']:.1f} s "
                 f"(models loaded: {', '.join(info['loaded']) or 'none'})")

    def _item_over(self, ray, w: _Worker, queue: collections.deque) -> None:
        job, ref = w.job, w.run_ref
        w.job, w.run_ref, w.state = None, None, ("idle", None)
        assert job is not None
        key = job.item.key
        try:
            record = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # raised in the worker's code: recorded, never lost or retried
            if not self._finished_anyway(job, w):
                self._failed(job, f"{w.where}: {_first_line(exc)}")
            return
        except ray.exceptions.RayError as exc:  # the worker died under the item (OOM, a lost node, killed), or Ray
            w.state, w.ready = ("restarting (loading models)", None), False
            if self._finished_anyway(job, w):
                return
            job.faults += 1
            why = _first_line(exc)
            if job.faults > MAX_ITEM_FAULTS:
                self._failed(job, f"gave up after {job.faults} workers died during it (last: {why})")
            else:
                queue.appendleft(job)
                self.log(f"[{w.name} {w.where}] died during item {key} ({why}); the item goes back to the queue")
            return
        finally:
            job.data = None
        if record["status"] == "done":
            self._done(job, record["glb"], record["worker"])
            reused = ", its models reused" if record.get("models_cached") else ""
            self.log(f"[{w.name} {w.where}] item {job.index}/{len(self.items)} {key}: done in "
                     f"{record['seconds']:.1f} s{reused} ({len(self.report.done)} finished)")
        elif record["status"] == "failed":  # the worker wrote the error file
            self.report.failed.append((key, record["why"]))
            self.log(f"[{w.name} {w.where}] item {job.index}/{len(self.items)} {key}: FAILED: "
                     f"{record['why'].splitlines()[0][:200] if record['why'].strip() else ''}")
        elif record["status"] == "busy":  # the worker still runs an item Ray had called lost: ask again later
            queue.appendleft(job)
            w.state, w.ready, w.ask_again_at = ("busy with an earlier item", None), False, time.perf_counter() + 1.0
        else:  # stopped on the worker by its host's own interrupt: recorded, so a rerun runs it again
            self._failed(job, f"{w.where}: interrupted on the worker")

    def _finished_anyway(self, job: _Job, w: _Worker) -> bool:
        """An item whose worker failed after publishing it is finished (its folder on the shared storage says so):
        counted as done, never run again or given an error file."""
        marker = self.output_dir / job.item.key / DONE_FILE
        if not marker.is_file():
            return False
        try:
            record = json.loads(marker.read_text())
        except (OSError, ValueError):
            return False
        self._done(job, record.get("glb", ""), record.get("worker", w.where))
        self.log(f"[{w.name} {w.where}] item {job.index}/{len(self.items)} {job.item.key}: done (a run that Ray "
                 "had called lost finished it)")
        return True

    def _done(self, job: _Job, glb: str, worker: str) -> None:
        self.report.done.append((job.item.key, glb))
        self.served[job.item.key] = worker
        if self.first_done_seconds is None:
            self.first_done_seconds = time.perf_counter() - self._t0

    def _failed(self, job: _Job, why: str) -> None:
        record_failure(self.output_dir, job.item, why, where="Ray batch")
        self.report.failed.append((job.item.key, why))
        self.log(f"item {job.index}/{len(self.items)} {job.item.key}: FAILED: {why.splitlines()[0][:200]}")

    def _cancel(self, ray) -> None:
        """Ctrl-C: end every worker, wait until Ray calls them gone (a dying worker must not write after the
        clean-up), then remove what the unfinished items left, and again a moment later for a worker that was
        still dying (a second Ctrl-C skips the waits, never the clean-up)."""
        try:
            for w in self.workers:
                ray.kill(w.actor, no_restart=True)
            for w in self.workers:
                try:
                    ray.get(w.actor.describe.remote(), timeout=10)
                except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                    pass
            drop_unfinished(self.output_dir, self.items)
            time.sleep(1.0)
        finally:
            drop_unfinished(self.output_dir, self.items)

    def _show(self) -> None:
        if self.board is None:
            return
        done, failed, skipped = len(self.report.done), len(self.report.failed), len(self.report.skipped)
        left = len(self.items) - done - failed - skipped
        lines = [(f"{w.name}{' ' + w.where if w.where else ''}", "gone" if w.gone else w.state[0],
                  None if w.gone else w.state[1]) for w in self.workers]
        self.board.show(lines, f"{done + skipped}/{len(self.items)} done ({skipped} before), {failed} failed, "
                               f"{left} to go")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return f"{type(exc).__name__}: {text.splitlines()[0][:300]}"
