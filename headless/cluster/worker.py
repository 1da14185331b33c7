"""A Ray worker of ``batch --ray``: :class:`TextureWorker`, one in-process ComfyUI engine per actor (per GPU).

Its constructor starts the engine on the worker's own ComfyUI installation (``--comfyui``, a path that exists on
every worker), loads the workflow and runs its loader nodes alone, so the model files are read once per worker,
not once per item: every item then runs on the same executor and takes the loaders' outputs from its cache (the
first item moves the models to the GPU, where ComfyUI keeps them). A problem found there (no ComfyUI at the path,
a missing model file, an output folder that is not on this node) is kept and told by :meth:`describe`, so the
driver names it before any item is handed out.

:meth:`run_item` writes the item's mesh (sent as data) into ``input/3d/genesistex_ray/<content hash>/``, runs the
item into ``<output>/<key>.partial/`` on the shared storage and publishes it there with the item layer of
:mod:`..runs.items`; only the item's record goes back. :meth:`progress` answers the driver's board from the
executor's own events (node, sampler step) while an item runs: the actor is threaded for that.

Plain Python: the driver makes it a Ray actor (``ray.remote(...)``), so nothing here imports Ray at load time.
"""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from ...gtex_core.errors import GTexError
from ..engine import HostOptions
from ..errors import HarnessError, RunError, RunInterrupted, WorkflowError
from ..runs import (
    BatchItem,
    open_work_dir,
    publish,
    record_failure,
    write_done,
)
from ..runs.single import check_model_files, execute, prepare, start_engine, written_files
from ..workflows import Overrides, apply_overrides, guess_arch, load_prompt, swap_loaders

#: Where the meshes the driver sends are written, under the worker's input folder (content-addressed).
RAY_MESHES = "3d/genesistex_ray"


@dataclass(frozen=True)
class WorkerSetup:
    """What every worker of one batch is given (sent once, when the actor is made).

    Attributes:
        comfy_path: the ComfyUI installation on the worker's node.
        workflow_name: the workflow's file name (its base name: a shipped one, or ``workflow_text`` saved under it).
        workflow_text: the workflow file's text when it is the user's own file (read on the driver), else None.
        overrides: the batch-wide overrides (each item adds its prompt, negative and seed).
        output_dir: the batch's output folder, on storage every worker shares at the same path.
        tiny_models: the tiny random-weight test models instead of the workflow's loaders.
        host_options: ComfyUI's device and precision options on the worker (its GPU is the one Ray gave it).
    """

    comfy_path: str
    workflow_name: str
    workflow_text: str | None
    overrides: Overrides
    output_dir: str
    tiny_models: bool = False
    host_options: HostOptions | None = None


@dataclass(frozen=True)
class MeshData:
    """An item's mesh and its companions as bytes: (path relative to the mesh's folder, content), mesh first."""

    digest: str
    files: tuple[tuple[str, bytes], ...]

    @property
    def size(self) -> int:
        return sum(len(b) for _, b in self.files)


class TextureWorker:
    """One ComfyUI engine with the workflow's models loaded; runs one item at a time (see the module's text)."""

    def __init__(self, setup: WorkerSetup):
        t0 = time.perf_counter()
        self.setup = setup
        self.where = f"{socket.gethostname()} pid {os.getpid()}"
        self.problem: str | None = None
        self.loaded: list[str] = []
        self._state: tuple[str, float | None] = ("loading models", None)
        self._lock = threading.Lock()
        self._loader_ids: list[str] = []
        self._running = threading.Lock()
        self.host = None
        try:
            self._start()
        except GTexError as exc:  # told by describe(): the driver stops the batch before any item
            self.problem = str(exc)
        self.load_seconds = time.perf_counter() - t0
        self._show("idle" if self.problem is None else "not started")

    # -- set-up (the constructor)
    def _start(self) -> None:
        s = self.setup
        out = Path(s.output_dir)
        if not out.is_dir() or not os.access(out, os.W_OK):
            raise RunError(f"the output folder {out} is not a writable folder on this worker: --output must be "
                           "storage that every Ray node shares at the same path (NFS, a shared volume)")
        comfy = Path(s.comfy_path)
        if not (comfy / "nodes.py").is_file():
            raise RunError(f"no ComfyUI at {comfy} on this worker: --comfyui must be a path that exists on every "
                           "Ray node (the installation in the workers' image)")
        self.host = start_engine(comfy, out, s.tiny_models, host_options=s.host_options)
        if not os.access(self.host.input_dir, os.W_OK):
            raise RunError(f"ComfyUI's input folder {self.host.input_dir} is not writable on this worker: the items' "
                           "meshes are written there (make it writable in the workers' image, or a volume)")
        if s.workflow_text is not None:  # the user's own file travels as text; it is saved under its base name
            folder = Path(tempfile.mkdtemp(prefix="genesistex_ray_"))
            self.workflow = str(folder / Path(PurePosixPath(s.workflow_name).name).name)
            Path(self.workflow).write_text(s.workflow_text, encoding="utf-8")
        else:
            self.workflow = s.workflow_name
        prompt = apply_overrides(load_prompt(self.workflow, self.host), Overrides(
            checkpoint=s.overrides.checkpoint, controlnet=s.overrides.controlnet, lora=s.overrides.lora,
            lora_strength=s.overrides.lora_strength))
        if s.tiny_models:
            prompt = swap_loaders(prompt, guess_arch(prompt))
        else:
            check_model_files(self.host, prompt)
        self.loaded = self._load_models(prompt)

    def _load_models(self, prompt: dict) -> list[str]:
        """Run the prompt's loader nodes (and what they read) alone on the executor every item reuses."""
        loaders = [nid for nid, node in prompt.items() if _is_loader(self.host, node["class_type"])]
        self._loader_ids = loaders
        if not loaders:
            return []
        needed, todo = set(), list(loaders)
        while todo:
            nid = todo.pop()
            if nid in needed:
                continue
            needed.add(nid)
            todo += [str(v[0]) for v in prompt[nid]["inputs"].values() if isinstance(v, list) and len(v) == 2]
        result = self.host.run_prompt({k: prompt[k] for k in needed}, outputs=loaders, fresh_executor=True,
                                      check=False, validate=False)
        if not result.success or result.errors:
            raise RunError(f"the workflow's models did not load: {result.error_summary(brief_gtex_errors=True)}")
        return sorted(prompt[n]["class_type"] for n in loaders)

    # -- what the driver asks
    def describe(self) -> dict:
        """Where this worker runs, its GPUs, how long the set-up took, and the problem that stops it (or None)."""
        gpus: list = []
        try:
            import ray

            if ray.is_initialized():  # outside an actor (a test of the class itself) there are none to tell, and
                gpus = [str(g) for g in ray.get_gpu_ids()]  # asking would start a Ray instance
        except ImportError:
            pass
        return {"where": self.where, "gpus": gpus, "load_seconds": round(self.load_seconds, 2),
                "loaded": self.loaded, "problem": self.problem}

    def progress(self) -> tuple[str, float | None]:
        """What the worker does now (its item, the node running, the step) and the step fraction (or None)."""
        with self._lock:
            return self._state

    def run_item(self, item: BatchItem, index: int, total: int, mesh: MeshData) -> dict:
        """Run one item into the shared output folder and publish it; returns its record: ``status`` "done" (with
        ``glb``, ``files``), "failed" (``why``; the error file is written), "interrupted" (the host's own
        interrupt stopped it; its folder was removed), or "busy" (another item runs here; this one did not start)."""
        if self.problem is not None:
            return {"status": "failed", "why": self.problem, "worker": self.where}
        if not self._running.acquire(blocking=False):  # one item at a time on one engine, whatever the driver sent
            return {"status": "busy", "worker": self.where}
        try:
            return self._run_item(item, index, total, mesh)
        finally:
            self._running.release()

    def _run_item(self, item: BatchItem, index: int, total: int, mesh: MeshData) -> dict:
        t0 = time.perf_counter()
        label = f"item {index}/{total} {item.key}"
        output_dir = Path(self.setup.output_dir)
        item_dir = output_dir / item.key
        work_dir = open_work_dir(output_dir, item)
        self._show(f"{label}: starting")
        try:
            mesh_path = self._write_mesh(mesh)
            ov = item.overrides(self.setup.overrides, filename_prefix=work_dir.name)
            prompt = prepare(self.host, self.workflow, ov, mesh_path, self.setup.tiny_models)
            result = execute(self.host, prompt, _BoardEvents(self, label), label=label, fresh=False)
            files = [str(item_dir / Path(f).relative_to(work_dir)) if Path(f).is_relative_to(work_dir) else f
                     for f in written_files(self.host, result)]
            cached = {str(n) for ev, d, *_ in result.messages if ev == "execution_cached" and isinstance(d, dict)
                      for n in d.get("nodes", [])}
            glb = write_done(work_dir, item, files, worker=self.where)
            record = {"status": "done", "glb": glb, "files": files, "worker": self.where,
                      "seconds": time.perf_counter() - t0,
                      "models_cached": bool(self._loader_ids) and set(self._loader_ids) <= cached}
            publish(work_dir, item_dir)  # the last step: after it the item is finished, whatever happens to us
            return record
        except RunInterrupted:
            shutil.rmtree(work_dir, ignore_errors=True)
            return {"status": "interrupted", "worker": self.where}
        except (RunError, WorkflowError, HarnessError) as exc:
            record_failure(output_dir, item, str(exc), where=f"Ray worker {self.where}")
            return {"status": "failed", "why": str(exc), "worker": self.where}
        finally:
            self._show("idle")

    # -- helpers
    def _write_mesh(self, mesh: MeshData) -> Path:
        """The mesh's files under ``input/3d/genesistex_ray/<digest>/``; their relative names come from the
        driver's own scan of the mesh's folder and are checked again: nothing is written outside that folder."""
        folder = (Path(self.host.input_dir) / RAY_MESHES / _safe_part(mesh.digest)).resolve()
        paths = []
        for rel, _ in mesh.files:  # every name checked before anything is written
            target = (folder / rel).resolve()
            if PurePosixPath(rel).is_absolute() or not target.is_relative_to(folder) or target == folder:
                raise RunError(f"the item's file name {rel!r} leaves its folder; nothing written")
            paths.append(target)
        for target, (_, data) in zip(paths, mesh.files):
            if target.is_file() and target.stat().st_size == len(data):
                continue  # content-addressed: the same item's mesh, written before (by this or another worker)
            target.parent.mkdir(parents=True, exist_ok=True)
            # workers sharing this input folder may write the same file at once: each writes its own temporary
            # file and renames it into place, so a reader never sees half of one
            part = target.with_name(f".{target.name}.{os.getpid()}.{threading.get_ident()}.part")
            part.write_bytes(data)
            os.replace(part, target)
        return paths[0]

    def _show(self, text: str, fraction: float | None = None) -> None:
        with self._lock:
            self._state = (text, fraction)


class _BoardEvents:
    """The executor's events (node started, sampler step) turned into the worker's :meth:`progress` answer."""

    def __init__(self, worker: TextureWorker, label: str):
        self.worker, self.label, self.prompt = worker, label, {}

    def start(self, prompt: dict, label: str = "") -> None:
        self.prompt = prompt

    def __call__(self, event: str, data) -> None:
        if not isinstance(data, dict) or data.get("node") is None:
            return
        node = self.prompt.get(str(data["node"]), {})
        title = node.get("_meta", {}).get("title") or node.get("class_type") or str(data["node"])
        if event == "executing":
            self.worker._show(f"{self.label}: {title}")
        elif event == "progress" and data.get("max"):
            value, top = data["value"], data["max"]
            self.worker._show(f"{self.label}: {title} {value}/{top}", float(value) / float(top))


def _is_loader(host, class_type: str) -> bool:
    """A node that reads model files and takes no per-item input: ComfyUI's loaders (category ``loaders`` or
    ``advanced/loaders``) and the tiny test models' stand-ins for them."""
    cls = host.node_class_mappings.get(class_type)
    category = str(getattr(cls, "CATEGORY", ""))
    return "loaders" in category.split("/") or class_type in ("GTexTestTinyCheckpoint", "GTexTestTinyControlNet")


def _safe_part(name: str) -> str:
    return "".join(c for c in name if c.isalnum())[:32] or "mesh"
