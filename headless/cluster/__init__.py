"""Batches on a Ray cluster (``batch --ray``): one worker actor per GPU, each with its own in-process ComfyUI
engine and the workflow's models loaded once; the items of :mod:`..runs.items`, written into shared storage.

- ``worker``: :class:`TextureWorker`, the actor's class (plain Python; no Ray import at load time).
- ``driver``: :class:`RayBatch`, which connects, makes the workers, hands the items out and handles faults and
  Ctrl-C.

Ray is an optional extra (``pip install 'genesistex[ray]'``); without it ``--ray`` says how to install it.
"""

from .driver import MAX_MESH_BYTES, MAX_WORKER_RESTARTS, RayBatch, import_ray
from .worker import MeshData, TextureWorker, WorkerSetup

__all__ = ["MAX_MESH_BYTES", "MAX_WORKER_RESTARTS", "MeshData", "RayBatch", "TextureWorker", "WorkerSetup",
           "import_ray"]
