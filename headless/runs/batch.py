"""``batch``: one workflow over many meshes or (mesh, prompt) items, resumable, one output folder per item.

:func:`batch_items` reads the items (a folder of meshes and/or a CSV), :func:`run_batch` runs each into
``<output>/<item key>/``: an item runs in ``<item key>.partial/`` and that folder becomes ``<item key>/`` (one
rename) only when it is complete, with its done marker (``genesistex_done.json``); finished items are skipped on
a rerun. So a folder without ``.partial`` is always a finished item, and an item stopped halfway (Ctrl-C, a
crash) leaves at most a ``.partial`` folder, removed when the item runs again: no orphan GLB beside the redone
one. A failing item gets ``<item key>/genesistex_error.txt`` and the batch goes on; Ctrl-C stops the batch after
removing the unfinished item's folder. A single run is :mod:`.single`'s; this module only loops, records and skips.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import re
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from ..engine import HostOptions
from ..errors import HarnessError, RunError, RunInterrupted, WorkflowError
from ..workflows import Overrides, apply_overrides, load_prompt
from .single import check_model_files, execute, prepare, start_engine, written_files
from .staging import MESH_SUFFIXES


@dataclass(frozen=True)
class BatchItem:
    """One item of a batch: a mesh and what to change for it (None: the batch's overrides or the workflow's)."""

    mesh: Path
    prompt: str | None = None
    negative: str | None = None
    seed: int | None = None

    @property
    def key(self) -> str:
        """Folder name of the item: the mesh's name plus a hash of everything that defines the item."""
        h = hashlib.sha256(json.dumps([str(self.mesh), self.prompt, self.negative, self.seed]).encode())
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", self.mesh.stem)[:40] or "mesh"
        # 16 hex digits (64 bits): with 8, two of 50,000 distinct rows shared a key about one run in four
        return f"{stem}-{h.hexdigest()[:16]}"

    def overrides(self, defaults: Overrides, **changes) -> Overrides:
        """``defaults`` with this item's prompt, negative and seed where it has them, and ``changes``."""
        return dataclasses.replace(defaults, prompt=self.prompt if self.prompt is not None else defaults.prompt,
                                   negative=self.negative if self.negative is not None else defaults.negative,
                                   seed=self.seed if self.seed is not None else defaults.seed, **changes)


def batch_items(meshes_dir: str | None, csv_file: str | None) -> list[BatchItem]:
    """The items of ``--meshes DIR`` (every mesh file in it) and ``--csv FILE`` (header mesh,prompt[,negative][,seed];
    mesh paths relative to the CSV's folder); RunError names the bad line or the repeated item."""
    items = []
    if meshes_dir:
        d = Path(meshes_dir).expanduser()
        if not d.is_dir():
            raise RunError(f"--meshes: {d} is not a folder")
        found = sorted(p for p in d.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.is_file())
        if not found:
            raise RunError(f"--meshes: no mesh files ({', '.join(MESH_SUFFIXES)}) in {d}")
        items += [BatchItem(p.resolve()) for p in found]
    if csv_file:
        path = Path(csv_file).expanduser()
        if not path.is_file():
            raise RunError(f"--csv: file not found: {path}")
        try:  # utf-8-sig: Excel's "CSV UTF-8" starts with a byte-order mark, which would rename the first column
            text = path.read_text(encoding="utf-8-sig")
        except UnicodeDecodeError as exc:
            raise RunError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason}); save it as \"CSV UTF-8\" "
                           "(Excel) or convert it, e.g. iconv -f latin1 -t utf-8") from None
        with io.StringIO(text, newline="") as fh:
            reader = csv.DictReader(fh)
            cols = [c.strip().lower() for c in (reader.fieldnames or [])]
            if "mesh" not in cols or "prompt" not in cols:
                raise RunError(f"{path}: the header must name the columns mesh,prompt (optional: negative,seed); "
                               f"got {reader.fieldnames}")
            for row_no, row in enumerate(reader, start=2):
                row = {k.strip().lower(): (v or "").strip() for k, v in row.items() if k}
                if not row.get("mesh"):
                    raise RunError(f"{path} line {row_no}: empty mesh")
                mesh = (path.parent / row["mesh"]).resolve()
                if not mesh.is_file():
                    raise RunError(f"{path} line {row_no}: mesh file not found: {mesh}")
                seed = row.get("seed") or None
                try:
                    seed = int(seed) if seed is not None else None
                except ValueError:
                    raise RunError(f"{path} line {row_no}: seed {seed!r} is not an integer") from None
                items.append(BatchItem(mesh, row.get("prompt") or None, row.get("negative") or None, seed))
    dupes = sorted(i.key for i, n in Counter(items).items() if n > 1)
    if dupes:
        raise RunError(f"the batch lists the same item twice: {dupes}")
    clashes = sorted(k for k, n in Counter(i.key for i in items).items() if n > 1)
    if clashes:  # distinct items whose folder names agree (not seen at 64 bits): they must not share one folder
        raise RunError(f"distinct batch items share the folder name {clashes}; change one prompt or seed")
    return items


@dataclass
class BatchReport:
    """What a batch did, per item key; :meth:`table` is what the CLI prints."""

    done: list = field(default_factory=list)  # (key, glb)
    skipped: list = field(default_factory=list)  # (key, glb)
    failed: list = field(default_factory=list)  # (key, message)

    def table(self) -> str:
        rows = [("item", "status", "result")]
        rows += [(k, "done", g) for k, g in self.done] + [(k, "skipped (done before)", g) for k, g in self.skipped]
        rows += [(k, "FAILED", m.splitlines()[0][:120]) for k, m in self.failed]
        w = [max(len(r[i]) for r in rows) for i in range(3)]
        lines = [" | ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
        lines.insert(1, "-+-".join("-" * x for x in w))
        lines.append(f"{len(self.done)} done, {len(self.skipped)} skipped, {len(self.failed)} failed")
        return "\n".join(lines)


DONE_FILE = "genesistex_done.json"
ERROR_FILE = "genesistex_error.txt"
PARTIAL_SUFFIX = ".partial"


def publish(work_dir: Path, item_dir: Path) -> None:
    """Make the finished ``work_dir`` the item's folder in one rename. An earlier failure's folder (its error file
    only) is replaced; a folder holding anything else (files of an older version's run) is kept under a dated
    name beside it, never merged into the new one or deleted."""
    if item_dir.exists():
        if {p.name for p in item_dir.iterdir()} <= {ERROR_FILE}:
            shutil.rmtree(item_dir)
        else:
            kept = item_dir.with_name(f"{item_dir.name}.before-{time.strftime('%Y%m%d-%H%M%S')}")
            item_dir.rename(kept)
    work_dir.rename(item_dir)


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
    for k, item in enumerate(items, start=1):
        item_dir = output_dir / item.key
        marker = item_dir / DONE_FILE
        if marker.is_file():
            report.skipped.append((item.key, json.loads(marker.read_text()).get("glb", "")))
            continue
        work_dir = output_dir / f"{item.key}{PARTIAL_SUFFIX}"
        if work_dir.exists():  # an earlier batch stopped inside this item: what it wrote is incomplete
            shutil.rmtree(work_dir)
        # The output folder stays the batch's for every item and the item's folder is in the save nodes'
        # filename_prefix: core SaveImage keeps the output folder it was created with, and the executor keeps
        # node objects between items (per-item output folders put item 2's texture in item 1's folder).
        # (every batch-wide override applies: --steps, --view-size, --texture-size and --lora were dropped here)
        ov = item.overrides(overrides, filename_prefix=work_dir.name)
        try:
            work_dir.mkdir(parents=True)
            prompt = prepare(host, workflow_name, ov, item.mesh, tiny_models)
            # the first item gets a fresh executor: node outputs cached by earlier runs in this process (same
            # graph, other output folder) would skip its export; later items reuse the loaded models
            result = execute(host, prompt, progress, label=f"item {k}/{len(items)} {item.key}", fresh=not ran)
            ran = True
            files = [str(item_dir / Path(f).relative_to(work_dir)) if Path(f).is_relative_to(work_dir) else f
                     for f in written_files(host, result)]  # (other save nodes keep their own prefix)
            glb = next((f for f in files if f.endswith(".glb")), "")
            (work_dir / DONE_FILE).write_text(json.dumps(
                {"mesh": str(item.mesh), "prompt": item.prompt, "negative": item.negative, "seed": item.seed,
                 "glb": glb, "files": files, "finished": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2))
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
            shutil.rmtree(work_dir, ignore_errors=True)
            item_dir.mkdir(parents=True, exist_ok=True)
            (item_dir / ERROR_FILE).write_text(f"{item}\n{exc}\n")
            report.failed.append((item.key, str(exc)))
    return report
