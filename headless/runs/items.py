"""The items of a batch and what a batch writes for each, shared by its three routes (in this process,
``--server``, ``--ray``): the route only decides where an item runs.

:func:`batch_items` reads the items (a folder of meshes and/or a CSV). Each item runs into
``<output>/<item key>.partial/`` (:func:`open_work_dir`), which becomes ``<output>/<item key>/`` in one rename
(:func:`publish`) only once it holds everything with its done marker (:func:`write_done`); finished items are
skipped on a rerun (:func:`pending_items`). So a folder without ``.partial`` is always a finished item, and an item
stopped halfway leaves at most a ``.partial`` folder, removed when the item runs again. A failing item gets
``<item key>/genesistex_error.txt`` (:func:`record_failure`). An item whose runner died under it (a server that
stopped answering, a Ray worker lost) goes back to the queue at most :data:`MAX_ITEM_FAULTS` times.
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

from ..errors import RunError
from ..workflows import Overrides
from .staging import MESH_SUFFIXES

#: How often one item may go back to the queue because what ran it stopped (a server, a Ray worker).
MAX_ITEM_FAULTS = 2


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


#: The marker of a finished item (its record), the reason of a failed one, the suffix of an unfinished folder.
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


def pending_items(items: list[BatchItem], output_dir: Path, report: BatchReport) -> list[tuple[int, BatchItem]]:
    """(1-based position, item) of every item still to run; those with a done marker go into ``report.skipped``."""
    pending = []
    for k, item in enumerate(items, start=1):
        marker = Path(output_dir) / item.key / DONE_FILE
        if marker.is_file():
            report.skipped.append((item.key, json.loads(marker.read_text()).get("glb", "")))
        else:
            pending.append((k, item))
    return pending


def work_dir_of(output_dir: Path, item: BatchItem) -> Path:
    return Path(output_dir) / f"{item.key}{PARTIAL_SUFFIX}"


def open_work_dir(output_dir: Path, item: BatchItem) -> Path:
    """An empty ``<key>.partial/`` for the item: what an earlier, stopped run left there is incomplete and goes; a
    link there is removed, never followed (not a folder of ours)."""
    work = work_dir_of(output_dir, item)
    if work.is_symlink():
        work.unlink()
    elif work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    return work


def write_done(work_dir: Path, item: BatchItem, files: list[str], **where) -> str:
    """The done marker in the item's work folder: the item, its files (paths in the published folder), ``where``
    (e.g. the server or worker that ran it) and the time. Returns the GLB among ``files`` ("" when none)."""
    glb = next((f for f in files if f.endswith(".glb")), "")
    (Path(work_dir) / DONE_FILE).write_text(json.dumps(
        {"mesh": str(item.mesh), "prompt": item.prompt, "negative": item.negative, "seed": item.seed,
         "glb": glb, "files": files, **where, "finished": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2))
    return glb


def record_failure(output_dir: Path, item: BatchItem, why: str, where: str = "") -> None:
    """The item failed: its unfinished folder goes and ``<key>/genesistex_error.txt`` says why (and where)."""
    shutil.rmtree(work_dir_of(output_dir, item), ignore_errors=True)
    item_dir = Path(output_dir) / item.key
    item_dir.mkdir(parents=True, exist_ok=True)
    (item_dir / ERROR_FILE).write_text(f"{item}\n" + (f"{where}\n" if where else "") + f"{why}\n")


def drop_unfinished(output_dir: Path, items: list[BatchItem]) -> None:
    """Remove every item's ``.partial`` folder (after a stop: what they hold is incomplete)."""
    for item in items:
        shutil.rmtree(work_dir_of(output_dir, item), ignore_errors=True)
