"""``batch --server URL``: the items of a batch run on running ComfyUI servers through ComfyUI's own HTTP API.

Per item: the mesh (and the companions inside its folder, the staging rules) is uploaded with ``/upload/image`` into
``input/3d/genesistex_remote/<content hash>/``, the prompt is queued with ``/prompt``, followed over ``/ws`` (node
and step progress per server on the board; ``/history/<id>`` is read when the prompt ends, and polled when the
socket cannot be opened), and what the output nodes wrote is fetched with ``/view`` into the item's folder, with the
same ``<key>.partial/`` → ``<key>/`` publishing, done and error markers and resume rules as the in-process batch
(:mod:`.batch`). Before anything is queued every server must answer, have every node type and input the workflow
uses (its ``/object_info``: a server with another GenesisTex version is named with the input that differs) and the
model files the loaders name.

Faults: a server that stops answering (connection refused or reset, a timeout) is dropped and its item goes back
to the queue for another server (at most :data:`MAX_SERVER_FAULTS` times per item); an item that fails in its
graph (a bad mesh) is recorded and not retried. Ctrl-C interrupts what runs (``/interrupt``), deletes what is
queued (``/queue``), removes the unfinished items' ``.partial`` folders and keeps everything finished. Header
values (``--server-header``, e.g. a token) are sent with every request and never printed.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import json
import shutil
import sys
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from . import remote_events, workflow
from .batch import DONE_FILE, ERROR_FILE, PARTIAL_SUFFIX, BatchItem, BatchReport, _publish
from .errors import RunError, RunInterrupted, WorkflowError
from .overrides import Overrides, apply_overrides, swap_loaders
from .runs import _guess_arch, prompt_for_specs
from .staging import MESH_SUFFIXES, companions

#: Where uploaded meshes go on a server, under its input folder (content-addressed, as the CLI's staging).
REMOTE_MESHES = "3d/genesistex_remote"
#: How often one item may go back to the queue because its server stopped answering.
MAX_SERVER_FAULTS = 2
#: Seconds between two looks at a queued prompt's history when its server's /ws cannot be followed.
POLL_SECONDS = 0.5
#: With /ws followed: seconds between two looks at the history anyway (a message lost on the way costs this).
WS_CHECK_SECONDS = 10.0


class ServerDown(Exception):
    """The server did not answer (refused, reset, timed out, or a 5xx): its items go to another server."""


class ItemFailed(Exception):
    """The item's own fault (its graph failed, the server refused its prompt): recorded, not retried."""


def _multipart(fields: dict[str, str], file_field: str, filename: str, data: bytes) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    parts = []
    for name, value in fields.items():
        parts.append(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n{value}\r\n".encode())
    parts.append(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{file_field}\"; filename=\"{filename}\"\r\n"
                 "Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"


@dataclass
class Server:
    """One ComfyUI server's HTTP API. ``headers`` (auth) go with every request and never into a message."""

    url: str
    headers: dict = field(default_factory=dict, repr=False)
    timeout: float = 60.0
    name: str = ""

    def __post_init__(self):
        self.url = self.url.rstrip("/")
        if not self.url.startswith(("http://", "https://")):
            raise RunError(f"--server {self.url}: give the server's address with http:// or https://")
        self.name = self.name or self.url
        self._uploaded: set[str] = set()  # input paths this batch uploaded or found identical there
        self._upload_lock = threading.Lock()

    def request(self, method: str, path: str, body: bytes | None = None, content_type: str | None = None,
                timeout: float | None = None) -> bytes:
        headers = dict(self.headers)
        if content_type:
            headers["Content-Type"] = content_type
        req = urllib.request.Request(self.url + path, data=body, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=timeout or self.timeout) as r:
                return r.read()
        except urllib.error.HTTPError as exc:
            text = exc.read().decode(errors="replace")[:2000]
            if exc.code >= 500:
                raise ServerDown(f"{self.name}: {method} {path} answered {exc.code}") from None
            raise urllib.error.HTTPError(exc.url, exc.code, text, exc.headers, None) from None
        except (urllib.error.URLError, ConnectionError, TimeoutError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise ServerDown(f"{self.name}: {method} {path} failed ({reason})") from None

    def get_json(self, path: str, timeout: float | None = None):
        return json.loads(self.request("GET", path, timeout=timeout))

    def post_json(self, path: str, obj) -> bytes:
        return self.request("POST", path, json.dumps(obj).encode(), "application/json")

    def upload(self, local: Path, subfolder: str) -> str:
        """Upload ``local`` into ``input/<subfolder>/``; returns the path the server stored it under (relative to
        its input folder). An identical file already there is reused (older servers would store a second copy
        under another name); a different one of that name is an error."""
        data = local.read_bytes()
        stored = f"{subfolder}/{local.name}"
        with self._upload_lock:
            if stored in self._uploaded:
                return stored
        try:
            there = self.view(local.name, subfolder, "input")
        except urllib.error.HTTPError:
            there = None  # not there (404)
        if there is not None:
            if there != data:
                raise RunError(f"{self.name}: {stored} exists there with other content; remove that folder on the "
                               "server")
            with self._upload_lock:
                self._uploaded.add(stored)
            return stored
        body, ctype = _multipart({"subfolder": subfolder, "type": "input"}, "image", local.name, data)
        try:
            answer = json.loads(self.request("POST", "/upload/image", body, ctype))
        except urllib.error.HTTPError as exc:
            raise RunError(f"{self.name}: uploading {local.name} was refused ({exc.code}: {exc.msg})") from None
        if answer.get("name") != local.name:  # renamed: another file of that name, and the references would break
            raise RunError(f"{self.name}: {subfolder}/{local.name} exists there with other content (the server "
                           f"stored the upload as {answer.get('name')!r}); remove that folder on the server")
        with self._upload_lock:
            self._uploaded.add(stored)
        return stored

    def queue(self, prompt: dict, client_id: str) -> str:
        try:
            answer = json.loads(self.post_json("/prompt", {"prompt": prompt, "client_id": client_id}))
        except urllib.error.HTTPError as exc:
            raise ItemFailed(f"{self.name} refused the prompt ({exc.code}): {exc.msg}") from None
        if answer.get("node_errors"):
            raise ItemFailed(f"{self.name} refused the prompt: {json.dumps(answer['node_errors'])[:1500]}")
        return str(answer["prompt_id"])

    def view(self, filename: str, subfolder: str, kind: str = "output") -> bytes:
        q = urllib.parse.urlencode({"filename": filename, "subfolder": subfolder, "type": kind})
        return self.request("GET", f"/view?{q}", timeout=max(self.timeout, 300))

    def interrupt(self, prompt_id: str) -> None:
        self.post_json("/interrupt", {"prompt_id": prompt_id})

    def delete_queued(self, prompt_ids: list[str]) -> None:
        self.post_json("/queue", {"delete": prompt_ids})


# ---------------------------------------------------------------------------------------------------- checks


def check_servers(servers: list[Server], prompt: dict) -> dict[str, dict]:
    """Every server answers and can run ``prompt`` (node types, inputs, COMBO values such as model files); the
    RunError names each server and what it lacks. Returns each server's node definitions (by url)."""
    problems, specs = [], {}
    for s in servers:
        try:
            info = s.get_json("/object_info", timeout=60)
        except (ServerDown, urllib.error.HTTPError, ValueError) as exc:
            problems.append(f"{s.name}: does not answer as a ComfyUI server ({exc})")
            continue
        specs[s.url] = workflow.specs_from_object_info(info)
        found = workflow.check_prompt(prompt, specs[s.url], [("GTexLoadMesh", "mesh_file")])  # uploaded per item
        if any("GTex" in p for p in found if "is not installed" in p):
            found.insert(0, "GenesisTex nodes are missing: install ComfyUI-GenesisTex there and restart it")
        elif any("another version" in p for p in found):
            found.insert(0, "its GenesisTex nodes are another version than this one: update both to the same")
        problems += [f"{s.name}: {p}" for p in found]
    if problems:
        raise RunError("servers that cannot run this batch (nothing was queued):\n  " + "\n  ".join(problems))
    return specs


# ---------------------------------------------------------------------------------------------------- items


def upload_mesh(server: Server, mesh: Path) -> str:
    """The mesh and the companions inside its folder, uploaded into a content-addressed folder on the server;
    returns the mesh's path relative to the server's input folder (what GTexLoadMesh takes)."""
    src = Path(mesh).resolve()
    if src.suffix.lower() not in MESH_SUFFIXES or not src.is_file():
        raise ItemFailed(f"{src}: not a mesh file ({', '.join(MESH_SUFFIXES)})")
    files = [src] + companions(src)
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.relative_to(src.parent).as_posix().encode() + b"\0" + f.read_bytes())
    folder = f"{REMOTE_MESHES}/{digest.hexdigest()[:16]}"
    stored = ""
    for f in files:
        rel_parent = f.relative_to(src.parent).parent.as_posix()
        path = server.upload(f, folder if rel_parent == "." else f"{folder}/{rel_parent}")
        if f == src:
            stored = path
    return stored


def _history_entry(server: Server, prompt_id: str):
    history = server.get_json(f"/history/{urllib.parse.quote(prompt_id)}")
    return history.get(prompt_id)


def _failure_text(entry: dict) -> str:
    for ev, data in (entry.get("status") or {}).get("messages") or []:
        if ev == "execution_error":
            return (f"{data.get('node_type')} (node {data.get('node_id')}): {data.get('exception_type', '')}: "
                    f"{data.get('exception_message', '')}".strip())
        if ev == "execution_interrupted":
            return f"interrupted on the server in {data.get('node_type')} (node {data.get('node_id')})"
    return json.dumps(entry.get("status"))[:1000]


def _outputs(entry: dict) -> list[dict]:
    """The files the output nodes wrote (``type`` output): GLBs (``3d``) and images."""
    found = []
    for node in (entry.get("outputs") or {}).values():
        for key in ("3d", "images"):
            for item in node.get(key) or []:
                if isinstance(item, dict) and item.get("filename") and item.get("type", "output") == "output":
                    found.append(item)
    return found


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
        self._events: dict[str, remote_events.ServerEvents] = {}  # server url -> its /ws listener
        self.follow_events, self.board = follow_events, board
        self._client_id = uuid.uuid4().hex

    # -- set-up
    def _base_prompt(self) -> dict:
        first = self.servers[0]
        try:
            specs = workflow.specs_from_object_info(first.get_json("/object_info", timeout=60))
        except (ServerDown, urllib.error.HTTPError, ValueError) as exc:
            raise RunError(f"{first.name}: does not answer as a ComfyUI server ({exc})") from None
        try:
            prompt = prompt_for_specs(self.workflow_name, specs)
            # the batch-wide settings once; prompt, negative and seed are the item's (_item_prompt)
            prompt = apply_overrides(prompt, dataclasses.replace(self.overrides, prompt=None, negative=None,
                                                                 seed=None, mesh=None, filename_prefix=None))
        except WorkflowError as exc:
            raise RunError(str(exc)) from None
        return swap_loaders(prompt, _guess_arch(prompt)) if self.tiny_models else prompt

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
                ended = events.wait(prompt_id, WS_CHECK_SECONDS, self._stop)
                if self._stop.is_set():
                    return None
            entry = _history_entry(server, prompt_id)
            status = (entry or {}).get("status") or {}
            if entry and (status.get("completed") or status.get("status_str") in ("success", "error")):
                return entry
            if time.time() > deadline:
                raise ServerDown(f"{server.name}: item {item.key} did not finish in {self.item_timeout:.0f} s")
            if ended or events is None or not events.following:
                time.sleep(POLL_SECONDS)

    def _run_item(self, server: Server, job: _Job, base: dict, slot: str) -> None:
        item = job.item
        item_dir = self.output_dir / item.key
        work_dir = self.output_dir / f"{item.key}{PARTIAL_SUFFIX}"
        if work_dir.exists():
            shutil.rmtree(work_dir)
        work_dir.mkdir(parents=True)
        t0 = time.perf_counter()
        label = f"[{server.name}] item {job.index}/{len(self.items)} {item.key}"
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
            status = entry.get("status") or {}
            if status.get("status_str") == "error" or not status.get("completed", True):
                raise ItemFailed(_failure_text(entry))
            self._show(slot, f"item {job.index}/{len(self.items)} {item.key}: downloading")
            files = []
            for out in _outputs(entry):
                target = work_dir / out.get("subfolder", "") / out["filename"]
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(server.view(out["filename"], out.get("subfolder", "")))
                files.append(str(item_dir / target.relative_to(work_dir)))
            glb = next((f for f in files if f.endswith(".glb")), "")
            (work_dir / DONE_FILE).write_text(json.dumps(
                {"mesh": str(item.mesh), "prompt": item.prompt, "negative": item.negative, "seed": item.seed,
                 "glb": glb, "files": files, "server": server.name, "prompt_id": prompt_id,
                 "finished": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2))
            with self._lock:
                self._in_flight.pop(item.key, None)
                if self._stop.is_set():
                    return
                _publish(work_dir, item_dir)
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
            with self._lock:
                self._in_flight.pop(item.key, None)
            shutil.rmtree(work_dir, ignore_errors=True)
            item_dir.mkdir(parents=True, exist_ok=True)
            (item_dir / ERROR_FILE).write_text(f"{item}\nserver {server.name}\n{exc}\n")
            with self._lock:
                self.report.failed.append((item.key, str(exc)))
            self.log(f"{label}: FAILED: {str(exc).splitlines()[0][:200]}")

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
            item_dir = self.output_dir / job.item.key
            item_dir.mkdir(parents=True, exist_ok=True)
            (item_dir / ERROR_FILE).write_text(f"{job.item}\n{why}\n")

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
        for k, item in enumerate(self.items, start=1):
            marker = self.output_dir / item.key / DONE_FILE
            if marker.is_file():
                self.report.skipped.append((item.key, json.loads(marker.read_text()).get("glb", "")))
            else:
                self._pending.append(_Job(item, k))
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
            events = remote_events.ServerEvents(s.url, s.headers, self._client_id,
                                                on_change=lambda pid, state: self._progress(pid, state),
                                                timeout=min(s.timeout, 10.0))
            if events.start():
                self._events[s.url] = events
            else:  # polling then; the socket is not retried (the server or a proxy in front does not take it)
                events.close()
                self.log(f"[{s.name}] no websocket ({events.why_not}): following its prompts on /history")

    def _progress(self, prompt_id: str, state: remote_events.PromptProgress) -> None:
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
            for item in self.items:  # what an item had fetched before the stop is incomplete
                shutil.rmtree(self.output_dir / f"{item.key}{PARTIAL_SUFFIX}", ignore_errors=True)
            raise RunInterrupted(f"interrupted with {len(self.report.done)} item(s) of this batch finished (kept); "
                                 "what was in flight was cancelled on its server; run the same command again to "
                                 "go on") from None
        with self._lock:
            for job in self._pending:  # every server is gone
                self.report.failed.append((job.item.key, "no server left to run it"))
            self._pending.clear()
        return self.report

    def _cancel(self) -> None:
        self._stop.set()
        with self._lock:
            flights = list(self._in_flight.values())
            self._in_flight.clear()
        for server, prompt_id, work_dir in flights:
            try:
                server.delete_queued([prompt_id])  # when it still waits in the server's queue
                running = server.get_json("/queue").get("queue_running") or []
                # only when it is ours that runs: older servers' /interrupt stops whatever runs, any client's
                if any(len(r) > 1 and r[1] == prompt_id for r in running):
                    server.interrupt(prompt_id)
            except (ServerDown, urllib.error.HTTPError, ValueError):
                pass
            shutil.rmtree(work_dir, ignore_errors=True)
            self.log(f"[{server.name}] cancelled prompt {prompt_id}")


def parse_servers(urls: list[str], servers_file: str | None, headers: list[str]) -> list[Server]:
    """Servers from ``--server URL`` (repeatable) and ``--servers-file`` (one URL per line, # comments), with the
    ``--server-header 'Name: value'`` headers; duplicates are refused."""
    all_urls = list(urls or [])
    if servers_file:
        path = Path(servers_file).expanduser()
        if not path.is_file():
            raise RunError(f"--servers-file: file not found: {path}")
        for line in path.read_text(encoding="utf-8-sig").splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                all_urls.append(line)
    parsed = {}
    for h in headers or []:
        name, sep, value = h.partition(":")
        if not sep or not name.strip():
            raise RunError("--server-header must look like 'Name: value' (the value is not shown here)")
        parsed[name.strip()] = value.strip()
    servers = [Server(u, parsed) for u in all_urls]
    seen = collections.Counter(s.url for s in servers)
    dupes = sorted(u for u, n in seen.items() if n > 1)
    if dupes:
        raise RunError(f"--server: {dupes} given more than once")
    return servers
