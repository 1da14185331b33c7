"""A model-free stand-in for the Ray batch's worker, of known duration: what the driver's own cost per item is
measured against (``benchmarks/bench_ray.py``). It has the worker's methods (:class:`~..cluster.TextureWorker`)
and writes each item with the same item layer, but starts no ComfyUI: an item is a sleep of a fixed length and a
one-line result file.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

from ..cluster import MeshData, WorkerSetup
from ..runs import BatchItem, open_work_dir, publish, write_done


def stand_in_worker(seconds: float) -> type:
    """A worker class whose every item takes ``seconds`` (a sleep) and writes ``result.txt``."""

    class StandInWorker:
        def __init__(self, setup: WorkerSetup):
            self.setup = setup
            self.where = f"{socket.gethostname()} pid {os.getpid()}"

        def describe(self) -> dict:
            return {"where": self.where, "gpus": [], "load_seconds": 0.0, "loaded": [], "problem": None}

        def progress(self) -> tuple[str, float | None]:
            return ("sleeping", None)

        def run_item(self, item: BatchItem, index: int, total: int, mesh: MeshData) -> dict:
            t0 = time.perf_counter()
            output_dir = Path(self.setup.output_dir)
            work_dir = open_work_dir(output_dir, item)
            time.sleep(seconds)
            (work_dir / "result.txt").write_text(f"{mesh.digest} {mesh.size}\n")
            files = [str(output_dir / item.key / "result.txt")]
            glb = write_done(work_dir, item, files, worker=self.where)
            publish(work_dir, output_dir / item.key)
            return {"status": "done", "glb": glb, "files": files, "worker": self.where,
                    "seconds": time.perf_counter() - t0, "models_cached": False}

    StandInWorker.__name__ = StandInWorker.__qualname__ = f"StandInWorker_{seconds:g}s"
    return StandInWorker
