"""A fake ComfyUI server on loopback that answers what a test tells it to, for the remote batch's hardening tests.

It speaks enough of ComfyUI's HTTP API for one item of a two-node workflow (``GTexLoadMesh`` → ``GTexExportGLB``):
``/object_info``, ``/view`` (inputs: never there; outputs: ``output_bytes``), ``/upload/image``, ``/prompt``,
``/history/<id>``, ``/queue``, ``/interrupt``; ``/ws`` answers 404 unless ``ws_messages`` is set (then it upgrades
and sends those frames). Each answer can be replaced by a test through ``answers[path] = (code, headers, body)``
or a callable taking the handler. Every request is recorded in ``requests`` as (method, path, headers, body).
"""

from __future__ import annotations

import json
import re
import threading
import traceback
import urllib.parse
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from comfyui_genesistex.headless.remote import websocket

#: The node definitions it claims (the inputs the tiny prompt uses).
INFO = {
    "GTexLoadMesh": {"input": {"required": {"mesh_file": [["a.obj"], {}]}}, "output": ["GTEX_MESH"],
                     "output_node": False, "category": "GenesisTex"},
    "GTexExportGLB": {"input": {"required": {"mesh": ["GTEX_MESH", {}], "filename_prefix": ["STRING", {}]}},
                      "output": ["STRING"], "output_node": True, "category": "GenesisTex"},
}
#: The workflow the fake runs (given to RemoteBatch in place of a shipped workflow's prompt).
PROMPT = {"1": {"class_type": "GTexLoadMesh", "inputs": {"mesh_file": "a.obj"}},
          "2": {"class_type": "GTexExportGLB", "inputs": {"mesh": ["1", 0], "filename_prefix": "x"}}}
PROMPT_ID = "prompt-1"


def history(outputs: list[dict], status: dict | None = None) -> dict:
    """A /history answer for PROMPT_ID with ``outputs`` as node 2's ``3d`` list."""
    return {PROMPT_ID: {"status": status or {"status_str": "success", "completed": True, "messages": []},
                        "outputs": {"2": {"3d": outputs}}}}


class FakeComfy:
    def __init__(self):
        self.requests: list[tuple[str, str, dict]] = []
        self.answers: dict = {}
        self.outputs = [{"filename": "item_00001_.glb", "subfolder": "genesistex_remote", "type": "output"}]
        self.output_bytes = b"glTF" + b"\0" * 60
        self.running: list = []  # what /queue says runs
        self.ws_messages: list[bytes] | None = None
        self.closed = threading.Event()
        fake = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args):
                pass

            def send(self, code: int, body: bytes, headers: dict | None = None):
                self.send_response(code)
                headers = {"Content-Type": "application/json", "Content-Length": str(len(body)), **(headers or {})}
                for k, v in headers.items():
                    if v is not None:
                        self.send_header(k, v)
                self.end_headers()
                self.wfile.write(body)

            def _route(self, method: str):
                length = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(length) if length else b""
                path = urllib.parse.urlsplit(self.path).path
                fake.requests.append((method, self.path, dict(self.headers), body))
                answer = fake.answers.get(path) or fake.answers.get(f"{method} {path}")
                if callable(answer):
                    return answer(self)
                if answer is not None:
                    code, headers, data = answer
                    return self.send(code, data if isinstance(data, bytes) else json.dumps(data).encode(), headers)
                return fake.default(self, method, path, body)

            def do_GET(self):
                self._route("GET")

            def do_POST(self):
                self._route("POST")

        self.errors: list[str] = []

        class Quiet(ThreadingHTTPServer):
            def handle_error(self, request, client_address):  # a client that hung up: kept, not printed
                fake.errors.append(traceback.format_exc())

        self.httpd = Quiet(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self._thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self._thread.start()

    def default(self, h, method: str, path: str, body: bytes):
        query = dict(urllib.parse.parse_qsl(urllib.parse.urlsplit(h.path).query))
        if path == "/object_info":
            return h.send(200, json.dumps(INFO).encode())
        if path == "/view":
            if query.get("type") == "input":
                return h.send(404, b"{}")
            return h.send(200, self.output_bytes, {"Content-Type": "application/octet-stream"})
        if path == "/upload/image":
            name = re.search(rb'filename="([^"]*)"', body).group(1).decode()
            return h.send(200, json.dumps({"name": name, "subfolder": "", "type": "input"}).encode())
        if path == "/prompt":
            return h.send(200, json.dumps({"prompt_id": PROMPT_ID, "number": 1, "node_errors": {}}).encode())
        if path.startswith("/history/"):
            return h.send(200, json.dumps(history(self.outputs)).encode())
        if path == "/queue" and method == "GET":
            return h.send(200, json.dumps({"queue_running": self.running, "queue_pending": []}).encode())
        if path in ("/queue", "/interrupt"):
            return h.send(200, b"{}")
        if path == "/ws" and self.ws_messages is not None:
            h.send_response(101)
            h.send_header("Upgrade", "websocket")
            h.send_header("Connection", "Upgrade")
            h.send_header("Sec-WebSocket-Accept", websocket.accept_key(h.headers["Sec-WebSocket-Key"]))
            h.end_headers()
            for message in self.ws_messages:
                h.wfile.write(websocket.encode_frame(websocket.TEXT, message, mask=b""))
            h.wfile.flush()
            while not self.closed.wait(0.1):  # the socket stays open, as a server's does between messages
                pass
            h.close_connection = True
            return None
        return h.send(404, b"{}")

    def paths(self, method: str | None = None) -> list[str]:
        return [p.split("?")[0] for m, p, _, _ in self.requests if method is None or m == method]

    def close(self):
        self.closed.set()
        self.httpd.shutdown()
        self.httpd.server_close()


@contextmanager
def fake_comfy():
    fake = FakeComfy()
    try:
        yield fake
    finally:
        fake.close()
