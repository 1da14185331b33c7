"""Runs in this process: one workflow run, resumable batches of them, and what is built on them (demo, report).

- ``single``: one run, as the CLI's ``run`` does it: prepare (load, override, check, validate), execute, the files
  it wrote; ``start_engine``, the engine on an installation.
- ``staging``: copying a mesh given on the command line (and its companions) into the input folder.
- ``progress``: ``ProgressPrinter``, the CLI's progress line; ``BatchBoard``, the server batch's board.
- ``items``: a batch's items and what is written for each, shared by every batch route: ``<key>.partial/``
  renamed to ``<key>/`` when done, done and error markers, the resume rule.
- ``batch``: the batch in this process (the ``--server`` and ``--ray`` routes are :mod:`..remote`, :mod:`..cluster`).
- ``demo``: the shipped pipeline on the bundled mesh with tiny models, and turntable pictures.
- ``report``: the quality report's ComfyUI part (model runs, reference images); imported by name
  (``from comfyui_genesistex.headless.runs import report``): it loads the evaluation modules.
"""

from .batch import run_batch
from .demo import run_demo, turntable
from .items import (
    DONE_FILE,
    ERROR_FILE,
    MAX_ITEM_FAULTS,
    PARTIAL_SUFFIX,
    BatchItem,
    BatchReport,
    batch_items,
    drop_unfinished,
    open_work_dir,
    pending_items,
    publish,
    record_failure,
    write_done,
)
from .progress import BatchBoard, ProgressPrinter
from .single import execute, overrides_from_args, prepare, run_workflow
from .staging import MESH_SUFFIXES, STAGED_MESHES, companions, mesh_files, stage_mesh

__all__ = [
    "DONE_FILE", "ERROR_FILE", "MAX_ITEM_FAULTS", "MESH_SUFFIXES", "PARTIAL_SUFFIX", "STAGED_MESHES", "BatchBoard",
    "BatchItem", "BatchReport", "ProgressPrinter", "batch_items", "companions", "drop_unfinished", "execute",
    "mesh_files", "open_work_dir", "overrides_from_args", "pending_items", "prepare", "publish", "record_failure",
    "run_batch", "run_demo", "run_workflow", "stage_mesh", "turntable", "write_done",
]
