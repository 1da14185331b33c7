"""One ComfyUI server's HTTP API for ``batch --server``, on the standard library; everything it answers is untrusted.

What a server (or whatever answers at its address) sends is checked before it is used: JSON answers are capped at
:data:`MAX_JSON_BYTES` and must have the shape ComfyUI's API gives (else :class:`BadAnswer`), downloads stream to
a new file (never an existing one, never through a link) up to :data:`MAX_DOWNLOAD_BYTES`, and a redirect to
another origin (scheme, host, port) is refused, so the ``--server-header`` values (a token) and the URL's
``user:password`` only ever go to the address they were given for. Every text that came from the server and may be
printed or written (an error body, a failure message) goes through :meth:`Server.redact`: our secrets replaced,
control characters and terminal escapes removed.
"""

from __future__ import annotations

import base64
import http.client
import json
import os
import re
import threading
import urllib.error
import urllib.parse
import urllib.request
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import RunError

#: The largest JSON answer taken (a real server with many node packs answers /object_info with a few MB).
MAX_JSON_BYTES = 64 * 1024 * 1024
#: The largest file taken from ``/view`` (a GLB with a 4k texture is tens of MB).
MAX_DOWNLOAD_BYTES = 2 * 1024 * 1024 * 1024
#: How much of an error answer's body is read and kept.
MAX_ERROR_BYTES = 64 * 1024
_CHUNK = 1 << 20
#: Terminal escape sequences (CSI, OSC and two-byte ESC forms) and the remaining control characters.
_ESCAPES = re.compile(r"\x1b\[[0-?]*[ -/]*[@-~]|\x1b\][^\x07\x1b]*(?:\x07|\x1b\\)?|\x1b[@-_]?")
_CONTROLS = re.compile(r"[\x00-\x08\x0b-\x1f\x7f-\x9f]")
#: An HTTP header name (RFC 9110 token).
_TOKEN = re.compile(r"[!#$%&'*+.^_`|~0-9A-Za-z-]+")


class ServerDown(Exception):
    """The server did not answer (refused, reset, timed out, or a 5xx): its items go to another server."""


class ItemFailed(Exception):
    """The item's own fault (its graph failed, the server refused its prompt): recorded, not retried."""


class BadAnswer(ItemFailed):
    """The server answered something ComfyUI's API does not (HTML, another shape, a name outside its folder, too
    much): the item fails with what was wrong; nothing of the answer is used."""


def printable(text: str) -> str:
    """``text`` without terminal escapes and control characters (newlines and tabs kept)."""
    return _CONTROLS.sub("", _ESCAPES.sub("", text))


def origin(url: str) -> tuple[str, str, int | None]:
    parts = urllib.parse.urlsplit(url)
    port = parts.port or {"http": 80, "https": 443}.get(parts.scheme)
    return parts.scheme.lower(), (parts.hostname or "").lower(), port


class _SameOriginRedirects(urllib.request.HTTPRedirectHandler):
    """Follows a redirect only within the server's own origin: urllib copies every header of the request to the
    new address, our credentials included."""

    def __init__(self, server_origin: tuple[str, str, int | None]):
        super().__init__()
        self.server_origin = server_origin

    def redirect_request(self, req, fp, code, msg, headers, newurl):
        target = urllib.parse.urljoin(req.full_url, newurl)
        if origin(target) != self.server_origin:
            scheme, host, port = origin(target)
            raise BadAnswer(f"it redirected {urllib.parse.urlsplit(req.full_url).path} to another address "
                            f"({scheme}://{host}:{port}); refused, so the credentials given for it go nowhere else")
        return super().redirect_request(req, fp, code, msg, headers, newurl)


def check_header(name: str, value: str) -> None:
    """A ``--server-header`` that cannot be sent as given is refused; the value is never shown."""
    if not _TOKEN.fullmatch(name):
        raise RunError(f"--server-header {printable(name)[:60]!r}: not a valid header name (letters, digits and "
                       "-_.!#$%&'*+^`|~ only)")
    if any(c in value for c in "\r\n\0") or _CONTROLS.search(value):
        raise RunError(f"--server-header {name}: the value contains a line break or another control character "
                       "(the value is not shown here); give it on one line")


def _secret_words(value: str) -> list[str]:
    """The words of a header value that are secret: all but a leading auth scheme ("Bearer", "Basic")."""
    words = value.split()
    return words[1:] if len(words) > 1 and words[0].isalpha() else words


def _read_capped(response, limit: int, what: str) -> bytes:
    length = response.headers.get("Content-Length")
    if length and length.isdigit() and int(length) > limit:
        raise BadAnswer(f"{what} answered {int(length)} bytes, more than this client takes ({limit} bytes)")
    data = response.read(limit + 1)
    if len(data) > limit:
        raise BadAnswer(f"{what} answered more than this client takes ({limit} bytes)")
    return data


@dataclass
class Server:
    """One ComfyUI server's HTTP API. ``headers`` (auth) go with every request to this origin and never into a
    message; ``user:password@`` in the URL becomes a Basic ``Authorization`` header and leaves the name."""

    url: str
    headers: dict = field(default_factory=dict, repr=False)
    timeout: float = 60.0
    name: str = ""

    def __post_init__(self):
        if not self.url.startswith(("http://", "https://")):
            shown = re.sub(r"^([^/]*//)?[^@/]*@", r"\1***@", self.url)  # no user:password in the message
            raise RunError(f"--server {printable(shown)[:200]}: give the server's address with http:// or "
                           "https://")
        parts = urllib.parse.urlsplit(self.url)
        self._secrets = [str(v) for v in self.headers.values()]
        if parts.username is not None or parts.password is not None:
            user = urllib.parse.unquote(parts.username or "")
            password = urllib.parse.unquote(parts.password or "")
            basic = base64.b64encode(f"{user}:{password}".encode()).decode()
            self.headers = {"Authorization": f"Basic {basic}", **self.headers}
            self._secrets += [password, basic] if password else [basic]
            netloc = parts.hostname or ""
            if parts.port:
                netloc += f":{parts.port}"
            parts = parts._replace(netloc=netloc)
        self.url = urllib.parse.urlunsplit(parts).rstrip("/")
        self.name = self.name or self.url
        # the parts of each secret (the token after "Bearer "), longest first, so no part of one shows
        self._secrets = sorted({p for s in self._secrets for p in [s, *_secret_words(s)] if len(p) >= 4},
                               key=len, reverse=True)
        self._opener = urllib.request.build_opener(_SameOriginRedirects(origin(self.url)))
        self._uploaded: set[str] = set()  # input paths this batch uploaded or found identical there
        self._upload_lock = threading.Lock()

    def redact(self, text: str) -> str:
        """``text`` (from the server, or naming it) fit to print or write: secrets replaced, no control codes."""
        for secret in self._secrets:
            text = text.replace(secret, "***")
        return printable(text)

    # -- requests
    def _open(self, method: str, path: str, body: bytes | None, content_type: str | None, timeout: float | None):
        headers = dict(self.headers)
        if content_type:
            headers["Content-Type"] = content_type
        req = urllib.request.Request(self.url + path, data=body, method=method, headers=headers)
        where = f"{self.name}: {method} {path.split('?')[0]}"
        try:
            return self._opener.open(req, timeout=timeout or self.timeout)
        except BadAnswer as exc:
            raise BadAnswer(f"{where}: {exc}") from None
        except urllib.error.HTTPError as exc:
            try:
                text = self.redact(exc.read(MAX_ERROR_BYTES).decode(errors="replace"))[:2000]
            except (OSError, http.client.HTTPException):
                text = ""
            if exc.code >= 500:
                raise ServerDown(f"{where} answered {exc.code}") from None
            raise urllib.error.HTTPError(exc.url, exc.code, text, exc.headers, None) from None
        except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
            reason = getattr(exc, "reason", None) or exc
            raise ServerDown(f"{where} failed ({self.redact(str(reason))[:300]})") from None
        except ValueError as exc:  # a header or URL urllib cannot send
            raise BadAnswer(f"{where}: cannot be sent ({self.redact(str(exc))[:200]})") from None

    def request(self, method: str, path: str, body: bytes | None = None, content_type: str | None = None,
                timeout: float | None = None, limit: int | None = None) -> bytes:
        """The answer's body (at most ``limit`` bytes, :data:`MAX_JSON_BYTES` when None; else BadAnswer)."""
        limit = MAX_JSON_BYTES if limit is None else limit
        with self._open(method, path, body, content_type, timeout) as r:
            try:
                return _read_capped(r, limit, f"{self.name}: {method} {path.split('?')[0]}")
            except (OSError, http.client.HTTPException) as exc:
                raise ServerDown(f"{self.name}: {method} {path.split('?')[0]} broke off ({exc})") from None

    def get_json(self, path: str, timeout: float | None = None):
        return self._json(self.request("GET", path, timeout=timeout), f"GET {path.split('?')[0]}")

    def post_json(self, path: str, obj) -> bytes:
        return self.request("POST", path, json.dumps(obj).encode(), "application/json")

    def _json(self, body: bytes, what: str):
        try:
            return json.loads(body)
        except ValueError:  # UnicodeDecodeError included
            start = self.redact(body[:80].decode(errors="replace")).strip()
            raise BadAnswer(f"{self.name}: {what} answered something that is not JSON (it starts {start!r})") \
                from None

    def get_object(self, path: str, what: str, timeout: float | None = None) -> dict:
        """A JSON object (a dict), as every ComfyUI endpoint we read answers; else BadAnswer."""
        answer = self.get_json(path, timeout=timeout)
        if not isinstance(answer, dict):
            raise BadAnswer(f"{self.name}: {what} answered a JSON {type(answer).__name__}, not an object")
        return answer

    # -- the endpoints
    def view(self, filename: str, subfolder: str, kind: str = "output", limit: int | None = None) -> bytes:
        q = urllib.parse.urlencode({"filename": filename, "subfolder": subfolder, "type": kind})
        return self.request("GET", f"/view?{q}", timeout=max(self.timeout, 300),
                            limit=MAX_DOWNLOAD_BYTES if limit is None else limit)

    def download(self, filename: str, subfolder: str, target: Path, limit: int | None = None) -> int:
        """Stream an output file into ``target``, a new file (an existing file or a link there is an error, never
        followed or overwritten); returns its size. Nothing stays at ``target`` when it fails."""
        limit = MAX_DOWNLOAD_BYTES if limit is None else limit
        q = urllib.parse.urlencode({"filename": filename, "subfolder": subfolder, "type": "output"})
        try:
            fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except FileExistsError:
            raise BadAnswer(f"{self.name}: it listed two outputs named {target.name!r}; nothing was "
                            "overwritten") from None
        size, ok = 0, False
        try:
            with os.fdopen(fd, "wb") as fh, self._open("GET", f"/view?{q}", None, None, max(self.timeout, 300)) as r:
                what = f"{self.name}: GET /view of {target.name}"
                length = r.headers.get("Content-Length")
                if length and length.isdigit() and int(length) > limit:
                    raise BadAnswer(f"{what} answered {int(length)} bytes, more than this client takes ({limit} bytes)")
                try:
                    while chunk := r.read(_CHUNK):
                        size += len(chunk)
                        if size > limit:
                            raise BadAnswer(f"{what} answered more than this client takes ({limit} bytes)")
                        fh.write(chunk)
                except (http.client.HTTPException, ConnectionError, TimeoutError) as exc:
                    raise ServerDown(f"{what} broke off ({exc})") from None
            ok = True
        finally:
            if not ok:
                target.unlink(missing_ok=True)
        return size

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
            there = self.view(local.name, subfolder, "input", limit=len(data) + 1)
        except (urllib.error.HTTPError, BadAnswer):
            there = None  # not there (404), or not this file (larger)
        if there is not None:
            if there != data:
                raise RunError(f"{self.name}: {stored} exists there with other content; remove that folder on the "
                               "server")
            with self._upload_lock:
                self._uploaded.add(stored)
            return stored
        body, ctype = multipart({"subfolder": subfolder, "type": "input"}, "image", local.name, data)
        try:
            answer = self._json(self.request("POST", "/upload/image", body, ctype), "POST /upload/image")
        except urllib.error.HTTPError as exc:
            raise RunError(f"{self.name}: uploading {local.name} was refused ({exc.code}: {exc.msg})") from None
        name = answer.get("name") if isinstance(answer, dict) else None
        if name != local.name:  # renamed: another file of that name, and the references would break
            raise RunError(f"{self.name}: {subfolder}/{local.name} exists there with other content (the server "
                           f"stored the upload as {self.redact(str(name))[:200]!r}); remove that folder on the "
                           "server")
        with self._upload_lock:
            self._uploaded.add(stored)
        return stored

    def queue(self, prompt: dict, client_id: str) -> str:
        try:
            answer = self._json(self.post_json("/prompt", {"prompt": prompt, "client_id": client_id}),
                                "POST /prompt")
        except urllib.error.HTTPError as exc:
            raise ItemFailed(f"{self.name} refused the prompt ({exc.code}): {exc.msg}") from None
        if not isinstance(answer, dict):
            raise BadAnswer(f"{self.name}: POST /prompt answered a JSON {type(answer).__name__}, not an object")
        if answer.get("node_errors"):
            raise ItemFailed(f"{self.name} refused the prompt: "
                             f"{self.redact(json.dumps(answer['node_errors']))[:1500]}")
        prompt_id = answer.get("prompt_id")
        if not isinstance(prompt_id, str) or not prompt_id or len(prompt_id) > 200 or printable(prompt_id) != \
                prompt_id:
            raise BadAnswer(f"{self.name}: POST /prompt answered no usable prompt_id "
                            f"({self.redact(repr(prompt_id))[:80]})")
        return prompt_id

    def history_entry(self, prompt_id: str) -> dict | None:
        """The prompt's ``/history`` entry (None while it has none)."""
        history = self.get_object(f"/history/{urllib.parse.quote(prompt_id, safe='')}", "GET /history")
        entry = history.get(prompt_id)
        if entry is not None and not isinstance(entry, dict):
            raise BadAnswer(f"{self.name}: GET /history answered a {type(entry).__name__} for the prompt, not an "
                            "object")
        return entry

    def interrupt(self, prompt_id: str) -> None:
        self.post_json("/interrupt", {"prompt_id": prompt_id})

    def delete_queued(self, prompt_ids: list[str]) -> None:
        self.post_json("/queue", {"delete": prompt_ids})

    def cancel(self, prompt_id: str) -> None:
        """Take ``prompt_id`` off the server: deleted from the queue, and interrupted when it is the one running
        (only then: older servers' /interrupt stops whatever runs, any client's). Best effort: a server that does
        not answer is left as it is."""
        try:
            self.delete_queued([prompt_id])
            queue = self.get_object("/queue", "GET /queue")
            running = queue.get("queue_running") or []
            if isinstance(running, list) and any(isinstance(r, list) and len(r) > 1 and r[1] == prompt_id
                                                 for r in running):
                self.interrupt(prompt_id)
        except (ServerDown, ItemFailed, urllib.error.HTTPError):
            pass


def multipart(fields: dict[str, str], file_field: str, filename: str, data: bytes) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    parts = []
    for name, value in fields.items():
        parts.append(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{name}\"\r\n\r\n{value}\r\n".encode())
    parts.append(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{file_field}\"; filename=\"{filename}\"\r\n"
                 "Content-Type: application/octet-stream\r\n\r\n".encode() + data + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"
