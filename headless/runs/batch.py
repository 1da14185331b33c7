"""``batch`` in this process: one workflow over many meshes or (mesh, prompt) items, resumable, one output folder
per item, with the item layer of :mod:`.items` (``<key>.partial/`` renamed to ``<key>/`` when complete, done and
error markers, finished items skipped on a rerun). A failing item is recorded and the batch goes on; Ctrl-C stops
the batch after removing the unfinished item's folder. A single run is :mod:`.single`'s; this module only loops.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from ..engine import HostOptions
from ..errors import HarnessError, RunError, RunInterrupted, WorkflowError
from ..workflows import Overrides, apply_overrides, load_prompt
from .items import (
    DONE_FILE,
    ERROR_FILE,
    PARTIAL_SUFFIX,
    BatchItem,
    BatchReport,
    batch_items,
    open_work_dir,
    pending_items,
    publish,
    record_failure,
    write_done,
)
from .single import check_model_files, execute, prepare, start_engine, written_files

# the item layer's names stay importable from here, where they were before it had a module
__all__ = ["DONE_FILE", "ERROR_FILE", "PARTIAL_SUFFIX", "BatchItem", "BatchReport", "batch_items", "publish",
           "run_batch"]


def run_batch(comfy_path: Path, workflow_name: str, items: list[BatchItem], overrides: Overrides,
              output_dir: Path, tiny_models: bool = False, progress=None,
              host_options: HostOptions | None = None) -> BatchReport:
    """Run every item into ``output_dir/<item key>/`` (see the module's text). An item with a done marker is
    skipped; a failing item is recorded (``genesistex_error.txt``) and the batch goes on; finished items are
    never touched again. Ctrl-C (RunInterrupted, KeyboardInterrupt) removes the current item's unfinished folder
    and stops the batch."""
    output_dir = Path(output_dir).resolve()
    host = start_engine(comfy_path, output_dir, tiny_models, host_options=host_options)
    prompt0 = load_prompt(workflow_name, host)  # a bad workflow fails the batch before any item runs
    if not tiny_models:
        check_model_files(host, apply_overrides(prompt0, Overrides(
            checkpoint=overrides.checkpoint, controlnet=overrides.controlnet)))
    report = BatchReport()
    ran = False
    for k, item in pending_items(items, output_dir, report):
        item_dir = output_dir / item.key
        work_dir = open_work_dir(output_dir, item)
        # The output folder stays the batch's for every item and the item's folder is in the save nodes'
        # filename_prefix: core SaveImage keeps the output folder it was created with, and the executor keeps
        # node objects between items (per-item output folders put item 2's texture in item 1's folder).
        # (every batch-wide override applies: --steps, --view-size, --texture-size and --lora were dropped here)
        ov = item.overrides(overrides, filename_prefix=work_dir.name)
        try:
            prompt = prepare(host, workflow_name, ov, item.mesh, tiny_models)
            # the first item gets a fresh executor: node outputs cached by earlier runs in this process (same
            # graph, other output folder) would skip its export; later items reuse the loaded models
            result = execute(host, prompt, progress, label=f"item {k}/{len(items)} {item.key}", fresh=not ran)
            ran = True
            files = [str(item_dir / Path(f).relative_to(work_dir)) if Path(f).is_relative_to(work_dir) else f
                     for f in written_files(host, result)]  # (other save nodes keep their own prefix)
            glb = write_done(work_dir, item, files)
            publish(work_dir, item_dir)
            report.done.append((item.key, glb))
        except KeyboardInterrupt:
            shutil.rmtree(work_dir, ignore_errors=True)
            raise
        except RunInterrupted as exc:
            shutil.rmtree(work_dir, ignore_errors=True)
            raise RunInterrupted(f"{exc}, item {k} of {len(items)} ({item.key}: its unfinished folder was removed); "
                                 f"{len(report.done)} item(s) finished in this batch; run the same command again "
                                 "to go on") from None
        except (RunError, WorkflowError, HarnessError) as exc:
            record_failure(output_dir, item, str(exc))
            report.failed.append((item.key, str(exc)))
    return report
