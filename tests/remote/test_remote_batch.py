"""``batch --server URL``: a batch split over two real ComfyUI servers through their HTTP API (upload, /prompt,
/history, /view), a server killed mid-batch, the checks before anything is queued, Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from batch_outputs import assert_complete, done_records

from comfyui_genesistex import cli
from comfyui_genesistex.headless import remote
from comfyui_genesistex.headless.errors import RunError
from comfyui_genesistex.headless.remote import dispatcher, servers
from comfyui_genesistex.headless.remote import events as remote_events
from comfyui_genesistex.headless.runs import batch
from comfyui_genesistex.headless.testing import comfy_servers
from comfyui_genesistex.headless.workflows import Overrides

FAST = "genesistex_fast_preview"
QUICK = ["--steps", "2", "--view-size", "128", "--texture-size", "256"]
SECRET = "Bearer s3cret-token-never-printed"


def test_a_batch_is_split_over_two_servers_and_resumes(capsys, two_servers, items_csv, tmp_path):
    a, b = two_servers
    out_dir = tmp_path / "out"
    argv = ["batch", FAST, "--server", a.url, "--server", b.url, "--server-header", f"Authorization: {SECRET}",
            "--tiny-models", "--csv", str(items_csv), "--output", str(out_dir), *QUICK]
    code = cli.main(argv)
    cap = capsys.readouterr()
    assert code == 0, cap.err
    assert "4 done, 0 skipped, 0 failed" in cap.out
    done = assert_complete(out_dir, 4)
    assert {r["server"] for r in done.values()} == {a.url, b.url}  # both servers worked
    assert SECRET.split()[1] not in cap.out + cap.err
    # the meshes went up with their companions, inside the content-addressed folder
    uploaded = {p.name for s in two_servers for p in (s.workdir / "input" / servers.REMOTE_MESHES).rglob("*")}
    assert {"fuze.obj", "fuze.obj.mtl", "fuze uv.jpg", "ico4uv.obj", "ico4uv.mtl"} <= uploaded
    finished = {p: p.stat().st_mtime_ns for p in out_dir.rglob("*") if p.is_file()}

    code = cli.main(argv)
    cap = capsys.readouterr()
    assert code == 0 and "0 done, 4 skipped, 0 failed" in cap.out
    assert {p: p.stat().st_mtime_ns for p in finished} == finished  # nothing downloaded twice


def test_a_server_that_dies_mid_batch_has_its_item_redone_elsewhere(two_servers, items_csv, tmp_path,
                                                                     tmp_path_factory, comfy_path):
    a, _ = two_servers
    out_dir = tmp_path / "out"
    items = batch.batch_items(None, str(items_csv))
    with comfy_servers.comfy_server(tmp_path_factory.mktemp("doomed"), comfy_path) as doomed:
        lines = []

        def log(text):
            lines.append(text)
            if f"[{doomed.url}]" in text and text.endswith(": queued") and doomed.proc.poll() is None:
                doomed.proc.kill()  # it dies holding an item

        run = remote.RemoteBatch([remote.Server(a.url), remote.Server(doomed.url)], FAST, items,
                                 Overrides(steps=2, view_size=128, texture_size=256), out_dir, tiny_models=True,
                                 log=log)
        report = run.run()
    assert not report.failed and len(report.done) == 4, "\n".join(lines)
    assert sorted(k for k, _ in report.done) == sorted(i.key for i in items)  # each item once
    assert any("stopped answering" in line and "goes to another server" in line for line in lines)
    done = assert_complete(out_dir, 4)
    assert {r["server"] for r in done.values()} == {a.url}


class _CountingServer(remote.Server):
    """A Server that records its requests by path (the /history looks), with the time of each."""

    def __post_init__(self):
        super().__post_init__()
        self.paths: list[str] = []
        self.times: list[tuple[float, str]] = []

    def request(self, method, path, *args, **kwargs):
        self.paths.append(path.split("?")[0])
        self.times.append((time.monotonic(), path.split("?")[0]))
        return super().request(method, path, *args, **kwargs)


class _EndRecordingBatch(remote.RemoteBatch):
    """Records when each prompt's end first came over the socket."""

    ended_at: dict[str, float]

    def _progress(self, prompt_id, state):
        if state.ended:
            self.ended_at.setdefault(prompt_id, time.monotonic())
        super()._progress(prompt_id, state)


class _RecordingBoard:
    def __init__(self):
        self.shown: list[tuple[list, str]] = []
        self.logged: list[str] = []

    def show(self, slots, overall):
        self.shown.append((slots, overall))

    def log(self, text):
        self.logged.append(text)

    def close(self):
        pass


def test_progress_comes_over_the_websocket_per_server(two_servers, items_csv, tmp_path):
    """Each server's /ws messages drive its board line (the node running, the sampler's steps); while a prompt
    runs its history is read only every WS_CHECK_SECONDS, not every half second (what holds at any machine speed:
    the socket's end message may come a while after the history shows the end, or before)."""
    servers = [_CountingServer(s.url) for s in two_servers]
    board = _RecordingBoard()
    items = batch.batch_items(None, str(items_csv))
    run = _EndRecordingBatch(servers, FAST, items, Overrides(steps=4, view_size=128, texture_size=256),
                             tmp_path / "out", tiny_models=True, board=board)
    run.ended_at = {}
    report = run.run()
    assert len(report.done) == 4 and not report.failed, board.logged
    assert not any("no websocket" in line for line in board.logged)
    done = done_records(tmp_path / "out")
    assert len(run.ended_at) == 4  # every prompt's end came over the socket
    for s in servers:
        ran = [r["prompt_id"] for r in done.values() if r["server"] == s.name]
        assert ran, s.name
        for prompt_id in ran:
            looks = [t for t, p in s.times if p == f"/history/{prompt_id}"]
            before_end = [t for t in looks if t < run.ended_at[prompt_id]]
            # the first look comes WS_CHECK_SECONDS after queueing at the earliest, then one per interval
            span = run.ended_at[prompt_id] - min(looks + [run.ended_at[prompt_id]])
            assert len(before_end) <= 1 + span / dispatcher.WS_CHECK_SECONDS, (s.name, prompt_id, len(before_end))
            after_end = [t for t in looks if t >= run.ended_at[prompt_id]]
            gaps = [b - a for a, b in zip(after_end, after_end[1:])]
            assert all(g >= 0.9 * dispatcher.POLL_SECONDS for g in gaps), gaps  # then on the poll interval, no faster
        steps = [text for slots, _ in board.shown for name, text, fraction in slots
                 if name == s.name and fraction is not None]
        assert any("Texture-space sampler" in t or "GTexTextureSpaceSampler" in t for t in steps), steps[:5]
        assert any(t.endswith(" 4/4") for t in steps)  # the last step of 4
    assert board.shown[-1][1].startswith("4/4 done")


def test_without_a_websocket_the_history_is_polled(two_servers, items_csv, tmp_path, monkeypatch):
    def refused(*args, **kwargs):
        raise remote_events.WebSocketError("the server answered 'HTTP/1.1 403 Forbidden', not 101")

    monkeypatch.setattr(remote_events, "WebSocket", refused)
    server = _CountingServer(two_servers[0].url)
    lines = []
    items = batch.batch_items(None, str(items_csv))[:2]
    report = remote.RemoteBatch([server], FAST, items, Overrides(steps=2, view_size=128, texture_size=256),
                                tmp_path / "out", tiny_models=True, log=lines.append).run()
    assert len(report.done) == 2 and not report.failed, lines
    assert f"[{server.name}] no websocket (the server answered 'HTTP/1.1 403 Forbidden', not 101): following its " \
           "prompts on /history" in lines
    assert sum(p.startswith("/history/") for p in server.paths) > 2  # polled
    assert_complete(tmp_path / "out", 2)


class _StubServer:
    """An HTTP server that answers /object_info with a real server's definitions, changed by ``edit``, and
    records every other request (nothing may be uploaded or queued when the checks fail)."""

    def __init__(self, real, edit):
        info = real.get("/object_info", timeout=60)
        edit(info)
        self.requests = []
        stub = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):
                pass

            def _answer(self, body: bytes, code: int = 200):
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self):
                if self.path == "/object_info":
                    return self._answer(json.dumps(info).encode())
                stub.requests.append(("GET", self.path))
                self._answer(b"{}", 404)

            def do_POST(self):
                stub.requests.append(("POST", self.path))
                self._answer(b"{}", 500)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def close(self):
        self.httpd.shutdown()


def _drop_genesistex(info):
    for k in [k for k in info if k.startswith("GTex") and not k.startswith("GTexTest")]:
        del info[k]


def _old_sampler(info):
    del info["GTexTextureSpaceSampler"]["input"]["required"]["align_temperature"]


@pytest.mark.parametrize(("edit", "expected"), [
    (_drop_genesistex, "GenesisTex nodes are missing: install ComfyUI-GenesisTex there"),
    (_old_sampler, "its GenesisTex nodes are another version"),
])
def test_a_server_that_cannot_run_the_workflow_is_refused_before_anything_is_queued(two_servers, items_csv,
                                                                                    tmp_path, edit, expected):
    a, _ = two_servers
    stub = _StubServer(a, edit)
    try:
        items = batch.batch_items(None, str(items_csv))
        with pytest.raises(RunError) as e:
            remote.RemoteBatch([remote.Server(a.url), remote.Server(stub.url)], FAST, items, Overrides(),
                               tmp_path / "out", tiny_models=True).run()
    finally:
        stub.close()
    msg = str(e.value)
    assert "nothing was queued" in msg and f"{stub.url}: {expected}" in msg
    assert a.url not in msg  # the good server is not blamed
    assert stub.requests == []  # no upload, no prompt
    assert not (tmp_path / "out").exists()


def test_a_missing_model_file_is_refused_before_anything_is_queued(two_servers, items_csv, tmp_path):
    a, b = two_servers
    history = (a.get("/history"), b.get("/history"))
    items = batch.batch_items(None, str(items_csv))
    with pytest.raises(RunError) as e:  # the real checkpoint loader, no --tiny-models: no such file on the servers
        remote.RemoteBatch([remote.Server(a.url), remote.Server(b.url)], FAST, items,
                           Overrides(checkpoint="no_such_model.safetensors"), tmp_path / "out").run()
    msg = str(e.value)
    assert f"{a.url}: node" in msg and f"{b.url}: node" in msg
    assert "ckpt_name 'no_such_model.safetensors' is not one of its values" in msg
    assert (a.get("/history"), b.get("/history")) == history


def test_ctrl_c_cancels_what_is_in_flight_and_resumes(two_servers, items_csv, tmp_path):
    """SIGINT to the CLI while an item runs on the server: exit 130, the prompt is taken off the server (queue
    empty, not running), no .partial folder; the same command then finishes every item."""
    a, _ = two_servers
    out_dir = tmp_path / "out"
    env = {k: v for k, v in os.environ.items() if k not in cli.ENV_COMFYUI}
    argv = [sys.executable, "-m", "comfyui_genesistex", "batch", FAST, "--server", a.url, "--tiny-models", "--csv",
            str(items_csv), "--output", str(out_dir), "--steps", "60", "--view-size", "128",
            "--texture-size", "256"]
    # SIGINT as from a terminal: a test run started in the background (a shell without job control) would
    # otherwise hand the CLI an ignored SIGINT, and Python then installs no KeyboardInterrupt for it
    proc = subprocess.Popen(argv, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    err = []
    try:
        for line in proc.stderr:
            err.append(line)
            if line.rstrip().endswith(": queued"):
                time.sleep(1.0)
                break
        proc.send_signal(signal.SIGINT)
        out, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(err) + rest
    assert proc.returncode == 130, text[-3000:]
    assert "stopped: interrupted with 0 item(s)" in text and "cancelled prompt" in text and "Traceback" not in text
    assert not list(out_dir.glob(f"*{batch.PARTIAL_SUFFIX}"))
    deadline = time.time() + 60
    while time.time() < deadline:
        queue = a.get("/queue")
        if not queue.get("queue_running") and not queue.get("queue_pending"):
            break
        time.sleep(0.5)
    assert not queue.get("queue_running") and not queue.get("queue_pending")

    proc = subprocess.run(argv[:argv.index("--steps")] + QUICK, capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert_complete(out_dir, 4)
