"""``batch --server URL``: the items of a batch run on running ComfyUI servers through ComfyUI's own HTTP API.

Per item: the mesh (and the companions inside its folder, the staging rules) is uploaded with ``/upload/image`` into
``input/3d/genesistex_remote/<content hash>/``, the prompt is queued with ``/prompt``, followed over ``/ws`` (node
and step progress per server on the board; ``/history/<id>`` is read when the prompt ends, and polled when the
socket cannot be opened), and what the output nodes wrote is fetched with ``/view`` into the item's folder, with the
same ``<key>.partial/`` → ``<key>/`` publishing, done and error markers and resume rules as the other batch
routes (:mod:`..runs.items`). Before anything is queued every server must answer, have every node type and input
the workflow uses (its ``/object_info``: a server with another GenesisTex version is named with the input that
differs) and the model files the loaders name.

Faults: a server that stops answering (connection refused or reset, a timeout) is dropped and its item goes back
to the queue for another server (at most :data:`MAX_SERVER_FAULTS` times per item); an item that fails in its
graph (a bad mesh) is recorded and not retried. Ctrl-C interrupts what runs (``/interrupt``), deletes what is
queued (``/queue``), removes the unfinished items' ``.partial`` folders and keeps everything finished. Header
values (``--server-header``, e.g. a token) are sent with every request and never printed.
"""

from __future__ import annotations

import collections
import dataclasses
import shutil
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from ..errors import RunError, RunInterrupted, WorkflowError
from ..runs import (
    DONE_FILE,
    ERROR_FILE,
    MAX_ITEM_FAULTS,
    BatchItem,
    BatchReport,
    drop_unfinished,
    open_work_dir,
    pending_items,
    publish,
    record_failure,
    write_done,
)
from ..workflows import (
    Overrides,
    apply_overrides,
    guess_arch,
    prompt_for_specs,
    swap_loaders,
)
from . import answers
from .events import PromptProgress, ServerEvents
from .http import ItemFailed, Server, ServerDown
from .servers import NotComfyUI, check_servers, node_specs, upload_mesh

__all__ = ["ItemTimedOut", "RemoteBatch"]

#: How often one item may go back to the queue because its server stopped answering (every route's limit).
MAX_SERVER_FAULTS = MAX_ITEM_FAULTS
#: Seconds between two looks at a queued prompt's history when its server's /ws cannot be followed.
POLL_SECONDS = 0.5
#: With /ws followed: seconds between two looks at the history anyway (a message lost on the way costs this).
WS_CHECK_SECONDS = 10.0


class ItemTimedOut(ItemFailed):
    """The item did not finish within ``--item-timeout``: taken off its server, recorded, not retried."""


@dataclass
class _Job:
    item: BatchItem
    index: int
    faults: int = 0


class RemoteBatch:
    """The dispatcher: one worker thread per server slot takes the next item, runs it, and puts it back when its
    server stopped answering."""

    def __init__(self, servers: list[Server], workflow_name: str, items: list[BatchItem], overrides: Overrides,
                 output_dir: Path, tiny_models: bool = False, per_server: int = 1, item_timeout: float = 3600.0,
                 log=None, board=None, follow_events: bool = True):
        if not servers:
            raise RunError("--server: give at least one ComfyUI server address")
        if per_server < 1:
            raise RunError(f"--per-server must be at least 1, got {per_server}")
        self.servers, self.items, self.overrides = servers, items, overrides
        self.output_dir = Path(output_dir).resolve()
        self.workflow_name, self.tiny_models = workflow_name, tiny_models
        self.per_server, self.item_timeout = per_server, item_timeout
        self.log = log or (board.log if board is not None else (lambda text: sys.stderr.write(text + "\n")))
        self.report = BatchReport()
        self.served: dict[str, str] = {}  # item key -> server name that finished it
        self._pending: collections.deque[_Job] = collections.deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._alive = {s.url for s in servers}
        self._running = 0  # items being run (one may come back to the queue when its server dies)
        self._in_flight: dict[str, tuple[Server, str, Path]] = {}  # item key -> (server, prompt id, work dir)
        self._prompts: dict[str, tuple[str, dict, _Job]] = {}  # prompt id -> (slot, prompt, job)
        self._slots: dict[str, tuple[str, float | None]] = {}  # slot -> (what it does, step fraction): the board
        self._events: dict[str, ServerEvents] = {}  # server url -> its /ws listener
        self.follow_events, self.board = follow_events, board
        self._client_id = uuid.uuid4().hex

    # -- set-up
    def _base_prompt(self) -> dict:
        try:
            specs = node_specs(self.servers[0])
        except NotComfyUI as exc:
            raise RunError(str(exc)) from None
        try:
            prompt = prompt_for_specs(self.workflow_name, specs)
            # the batch-wide settings once; prompt, negative and seed are the item's (_item_prompt)
            prompt = apply_overrides(prompt, dataclasses.replace(self.overrides, prompt=None, negative=None,
                                                                 seed=None, mesh=None, filename_prefix=None))
        except WorkflowError as exc:
            raise RunError(str(exc)) from None
        return swap_loaders(prompt, guess_arch(prompt)) if self.tiny_models else prompt

    def _item_prompt(self, base: dict, item: BatchItem, mesh_path: str) -> dict:
        per_item = Overrides(prompt=self.overrides.prompt, negative=self.overrides.negative, seed=self.overrides.seed)
        ov = item.overrides(per_item, mesh=mesh_path,
                            filename_prefix=f"genesistex_remote/{item.key}-{uuid.uuid4().hex[:8]}")
        try:
            return apply_overrides(base, ov)
        except WorkflowError as exc:
            raise ItemFailed(str(exc)) from None

    # -- one item on one server
    def _wait_for(self, server: Server, prompt_id: str, item: BatchItem) -> dict | None:
        """The prompt's history entry once it has ended (None when the batch stops first). With the server's
        socket open the end comes as a message and the history is read then (and every
        :data:`WS_CHECK_SECONDS` in case a message went missing); without one the history is polled."""
        events = self._events.get(server.url)
        deadline = time.time() + self.item_timeout
        while True:
            if self._stop.is_set():
                return None
            ended = False
            if events is not None and events.following:
                ended = events.wait(prompt_id, max(0.0, min(WS_CHECK_SECONDS, deadline - time.time())), self._stop)
                if self._stop.is_set():
                    return None
            entry = server.history_entry(prompt_id)
            if answers.ended(entry):
                return entry
            if time.time() > deadline:
                raise ItemTimedOut(f"{server.name}: item {item.key} did not finish in {self.item_timeout:.0f} s "
                                   "(--item-timeout); it was taken off the server")
            if ended or events is None or not events.following:
                time.sleep(POLL_SECONDS)

    def _run_item(self, server: Server, job: _Job, base: dict, slot: str) -> None:
        item = job.item
        item_dir = self.output_dir / item.key
        work_dir = open_work_dir(self.output_dir, item)
        t0 = time.perf_counter()
        label = f"[{server.name}] item {job.index}/{len(self.items)} {item.key}"
        prompt_id = None
        try:
            self._show(slot, f"item {job.index}/{len(self.items)} {item.key}: uploading {Path(item.mesh).name}")
            mesh_path = upload_mesh(server, item.mesh)
            prompt = self._item_prompt(base, item, mesh_path)
            self._show(slot, f"item {job.index}/{len(self.items)} {item.key}: queueing")
            prompt_id = server.queue(prompt, self._client_id)
            events = self._events.get(server.url)
            if events is not None:
                events.watch(prompt_id)
            with self._lock:
                self._in_flight[item.key] = (server, prompt_id, work_dir)
                self._prompts[prompt_id] = (slot, prompt, job)
            self.log(f"{label}: queued")
            self._show(slot, f"item {job.index}/{len(self.items)} {item.key}: queued")
            entry = self._wait_for(server, prompt_id, item)
            if entry is None:
                return  # stopped
            if answers.failed(entry):
                raise ItemFailed(answers.failure_text(entry))
            self._show(slot, f"item {job.index}/{len(self.items)} {item.key}: downloading")
            files = []
            for out in answers.outputs(entry, reserved=(DONE_FILE, ERROR_FILE)):
                target = work_dir / out.relative
                target.parent.mkdir(parents=True, exist_ok=True)
                server.download(out.filename, out.subfolder, target)
                files.append(str(item_dir / out.relative))
            glb = write_done(work_dir, item, files, server=server.name, prompt_id=prompt_id)
            with self._lock:
                self._in_flight.pop(item.key, None)
                if self._stop.is_set():
                    return
                publish(work_dir, item_dir)
                self.report.done.append((item.key, glb))
                self.served[item.key] = server.name
                n_done = len(self.report.done)
            self.log(f"{label}: done in {time.perf_counter() - t0:.1f} s ({n_done} finished)")
        except ServerDown as exc:
            with self._lock:
                self._in_flight.pop(item.key, None)
            shutil.rmtree(work_dir, ignore_errors=True)
            self._server_fault(server, job, str(exc))
        except (ItemFailed, RunError) as exc:
            if isinstance(exc, ItemTimedOut) and prompt_id is not None:
                server.cancel(prompt_id)
            self._item_failed(server, job, work_dir, str(exc))
        except Exception as exc:  # noqa: BLE001 - whatever else an answer caused: the item ends failed, never lost
            self._item_failed(server, job, work_dir, f"{server.name}: {type(exc).__name__}: {exc}")

    def _item_failed(self, server: Server, job: _Job, work_dir: Path, why: str) -> None:
        """Record the item as failed: its error file holds the reason (secrets and control codes removed)."""
        item, why = job.item, server.redact(why)
        with self._lock:
            self._in_flight.pop(item.key, None)
        record_failure(self.output_dir, item, why, where=f"server {server.name}")
        with self._lock:
            self.report.failed.append((item.key, why))
        first = why.splitlines()[0][:200] if why.strip() else why
        self.log(f"[{server.name}] item {job.index}/{len(self.items)} {item.key}: FAILED: {first}")

    def _item_over(self, slot: str, server: Server) -> None:
        with self._lock:
            ours = [pid for pid, (sl, _, _) in self._prompts.items() if sl == slot]
            for pid in ours:
                del self._prompts[pid]
        events = self._events.get(server.url)
        for pid in ours:
            if events is not None:
                events.forget(pid)
        self._show(slot, "idle")

    def _server_fault(self, server: Server, job: _Job, why: str) -> None:
        why = server.redact(why)
        with self._lock:
            self._alive.discard(server.url)
            job.faults += 1
            if job.faults > MAX_SERVER_FAULTS:
                msg = f"gave up after {job.faults} servers stopped answering during it (last: {why})"
                self.report.failed.append((job.item.key, msg))
                give_up = True
            else:
                self._pending.appendleft(job)
                give_up = False
        self.log(f"[{server.name}] stopped answering ({why}); it gets no more items" +
                 ("" if give_up else f"; item {job.item.key} goes to another server"))
        if give_up:
            record_failure(self.output_dir, job.item, why)

    def _worker(self, server: Server, base: dict, slot: str) -> None:
        while not self._stop.is_set():
            with self._lock:
                if server.url not in self._alive:
                    return
                if not self._pending:
                    if not self._running:  # nothing queued, nothing that could come back from a dying server
                        return
                    job = None
                else:
                    job = self._pending.popleft()
                    self._running += 1
            if job is None:
                time.sleep(POLL_SECONDS)
                continue
            try:
                self._run_item(server, job, base, slot)
            finally:
                self._item_over(slot, server)
                with self._lock:
                    self._running -= 1
        self._show(slot, "stopped" if server.url not in self._alive else "finished")

    # -- the batch
    def run(self) -> BatchReport:
        base = self._base_prompt()
        check_servers(self.servers, base)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self._pending.extend(_Job(item, k) for k, item in pending_items(self.items, self.output_dir, self.report))
        slots = [(s, s.name if self.per_server == 1 else f"{s.name} #{k + 1}")
                 for s in self.servers for k in range(self.per_server)]
        for _, slot in slots:
            self._slots[slot] = ("waiting", None)
        if self.follow_events:
            self._start_events()
        threads = [threading.Thread(target=self._worker, args=(s, base, slot), name=f"gtex-{slot}", daemon=True)
                   for s, slot in slots]
        for t in threads:
            t.start()
        try:
            return self._wait_for_workers(threads)
        finally:
            for events in self._events.values():
                events.close()
            if self.board is not None:
                self.board.close()

    def _start_events(self) -> None:
        for s in self.servers:
            events = ServerEvents(s.url, s.headers, self._client_id,
                                                on_change=lambda pid, state: self._progress(pid, state),
                                                timeout=min(s.timeout, 10.0))
            if events.start():
                self._events[s.url] = events
            else:  # polling then; the socket is not retried (the server or a proxy in front does not take it)
                events.close()
                self.log(f"[{s.name}] no websocket ({events.why_not}): following its prompts on /history")

    def _progress(self, prompt_id: str, state: PromptProgress) -> None:
        with self._lock:
            found = self._prompts.get(prompt_id)
        if found is None or state.node is None:
            return
        slot, prompt, job = found
        node = prompt.get(state.node, {})
        title = node.get("_meta", {}).get("title") or node.get("class_type") or state.node
        text = f"item {job.index}/{len(self.items)} {job.item.key}: {title}"
        if state.max:
            text += f" {state.value}/{state.max}"
        self._show(slot, text, fraction=state.value / state.max if state.max else None)

    def _show(self, slot: str, text: str, fraction: float | None = None) -> None:
        with self._lock:
            self._slots[slot] = (text, fraction)
            if self.board is None:
                return
            lines = [(name, value, frac) for name, (value, frac) in self._slots.items()]
            done, failed, skipped = len(self.report.done), len(self.report.failed), len(self.report.skipped)
        left = len(self.items) - done - failed - skipped
        self.board.show(lines, f"{done + skipped}/{len(self.items)} done ({skipped} before), {failed} failed, "
                               f"{left} to go")

    def _wait_for_workers(self, threads: list[threading.Thread]) -> BatchReport:
        try:
            while any(t.is_alive() for t in threads):
                for t in threads:
                    t.join(timeout=0.2)
                with self._lock:
                    stranded = bool(self._pending) and not self._alive
                if stranded:
                    break
        except KeyboardInterrupt:
            self._cancel()
            for t in threads:  # they stop at their next look at the server
                t.join(timeout=2 * POLL_SECONDS + 5)
            drop_unfinished(self.output_dir, self.items)  # what an item had fetched before the stop is incomplete
            raise RunInterrupted(f"interrupted with {len(self.report.done)} item(s) of this batch finished (kept); "
                                 "what was in flight was cancelled on its server; run the same command again to "
                                 "go on") from None
        with self._lock:
            for job in self._pending:  # every server is gone
                self.report.failed.append((job.item.key, "no server left to run it"))
            self._pending.clear()
            accounted = {key for key, _ in self.report.done + self.report.failed + self.report.skipped}
            for item in self.items:  # a worker that ended without recording its item (a bug): never a silent gap
                if item.key not in accounted:
                    self.report.failed.append((item.key, "its worker stopped before the item ended (see the log)"))
                    drop_unfinished(self.output_dir, [item])
        return self.report

    def _cancel(self) -> None:
        self._stop.set()
        with self._lock:
            flights = list(self._in_flight.values())
            self._in_flight.clear()
        for server, prompt_id, work_dir in flights:
            server.cancel(prompt_id)
            shutil.rmtree(work_dir, ignore_errors=True)
            self.log(f"[{server.name}] cancelled prompt {prompt_id}")
