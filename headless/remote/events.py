"""Following a ComfyUI server's ``/ws`` messages for a batch's prompts: which node runs, its step progress, and the
moment a prompt ends (the server sends ``executing`` with no node after it wrote the prompt's history).

One :class:`ServerEvents` per server listens on a thread. When the socket cannot be opened (an old proxy, a
server without websockets) or drops, :attr:`ServerEvents.following` turns False and the batch polls
``/history`` as before; a dropped socket is re-opened in the background. Nothing here changes a run.
"""

from __future__ import annotations

import collections
import json
import threading
import time
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass

from .websocket import TEXT, WebSocket, WebSocketError

#: Seconds between two tries to re-open a dropped socket.
RECONNECT_SECONDS = 2.0
#: Messages that end a prompt, besides ``executing`` with ``node`` None.
_ENDING = ("execution_success", "execution_error", "execution_interrupted")


@dataclass
class PromptProgress:
    """What a server last said about one prompt."""

    node: str | None = None  # id of the node running
    value: int = 0
    max: int = 0
    ended: bool = False
    messages: int = 0


def _count(value) -> int:
    """A step count from a message: a non-negative int (a bool, text or a float with a fraction is refused)."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
        raise ValueError(f"not a step count: {value!r}")
    return max(0, int(value))


class ServerEvents:
    """The ``/ws`` listener of one server for one client id. ``on_change(prompt_id, progress)`` is called on the
    listener thread after each message about one of the batch's prompts."""

    def __init__(self, url: str, headers: dict, client_id: str,
                 on_change: Callable[[str, PromptProgress], None] | None = None, timeout: float = 10.0):
        parts = urllib.parse.urlsplit(url)
        scheme = "wss" if parts.scheme == "https" else "ws"
        query = urllib.parse.urlencode({"clientId": client_id})
        self.ws_url = f"{scheme}://{parts.netloc}{parts.path.rstrip('/')}/ws?{query}"
        self.headers, self.timeout, self.on_change = headers, timeout, on_change
        self.prompts: dict[str, PromptProgress] = {}
        self._unclaimed: collections.OrderedDict[str, PromptProgress] = collections.OrderedDict()
        self.following = False
        self.why_not = ""  # why the socket is not open (for the log)
        self.messages = 0
        self.malformed = 0  # messages dropped because they were not what ComfyUI sends
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._ws: WebSocket | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> bool:
        """Open the socket (before any prompt is queued, so no message is missed) and start listening; False
        (with :attr:`why_not`) when it cannot be opened: the batch then polls."""
        self._open()
        self._thread = threading.Thread(target=self._listen, name=f"gtex-ws-{self.ws_url}", daemon=True)
        self._thread.start()
        return self.following

    def _open(self) -> None:
        try:
            ws = WebSocket(self.ws_url, self.headers, timeout=self.timeout)
        except (OSError, WebSocketError) as exc:
            with self._cond:
                self.following, self.why_not = False, str(exc) or type(exc).__name__
                self._cond.notify_all()
            return
        ws.settimeout(1.0)  # to look at the stop flag
        with self._cond:
            self._ws, self.following, self.why_not = ws, True, ""

    def _listen(self) -> None:
        try:
            self._listen_until_closed()
        except Exception as exc:  # noqa: BLE001 - a bug or an answer we did not foresee: the batch polls instead
            with self._cond:
                self._ws, self.following = None, False
                self.why_not = f"the listener stopped ({type(exc).__name__}: {exc})"
                self._cond.notify_all()

    def _listen_until_closed(self) -> None:
        while not self._stop.is_set():
            ws = self._ws
            if ws is None or not self.following:
                self._stop.wait(RECONNECT_SECONDS)
                if not self._stop.is_set():
                    self._open()
                continue
            try:
                kind, data = ws.recv()
            except TimeoutError:
                continue
            except (OSError, WebSocketError) as exc:
                ws.close()
                with self._cond:
                    self._ws, self.following, self.why_not = None, False, str(exc)
                    self._cond.notify_all()
                continue
            if kind == TEXT:
                self._message(data)

    def _message(self, data: bytes) -> None:
        """One message from the server; one that is not what ComfyUI sends (other types, a value that is not a
        number) is counted in :attr:`malformed` and changes nothing."""
        try:
            msg = json.loads(data)
            event, body = msg.get("type"), msg.get("data") or {}
            prompt_id = body.get("prompt_id") if isinstance(body, dict) else None
            if not isinstance(prompt_id, str) or not prompt_id:
                return
            node = body.get("node")
            node = None if node is None else str(node)
            value, most = (_count(body.get("value")), _count(body.get("max"))) if event == "progress" else (0, 0)
        except (ValueError, AttributeError, TypeError, OverflowError):
            self.malformed += 1
            return
        with self._cond:
            self.messages += 1
            state = self.prompts.get(prompt_id)
            if state is None:
                # a prompt can start before its worker called watch() (the answer to /prompt comes first); kept
                # for a while in case it is ours (another client on a shared id: dropped as it ages)
                state = self._unclaimed.setdefault(prompt_id, PromptProgress())
                while len(self._unclaimed) > 64:
                    self._unclaimed.popitem(last=False)
            state.messages += 1
            if event == "executing":
                if node is None:
                    state.ended = True
                else:
                    state.node, state.value, state.max = node, 0, 0
            elif event == "progress":
                state.value, state.max = min(value, most) if most else value, most
                if node is not None:
                    state.node = node
            elif event in _ENDING:
                state.ended = True
            self._cond.notify_all()
            snapshot = PromptProgress(state.node, state.value, state.max, state.ended, state.messages)
        if self.on_change is not None and prompt_id in self.prompts:
            self.on_change(prompt_id, snapshot)

    def watch(self, prompt_id: str) -> None:
        """Follow ``prompt_id`` (call right after queueing it; what came before the call is kept)."""
        with self._cond:
            self.prompts[prompt_id] = self._unclaimed.pop(prompt_id, None) or PromptProgress()

    def forget(self, prompt_id: str) -> None:
        with self._cond:
            self.prompts.pop(prompt_id, None)

    def wait(self, prompt_id: str, seconds: float, stop: threading.Event) -> bool:
        """Wait up to ``seconds`` for ``prompt_id`` to end, the socket to drop or ``stop``; True when it ended."""
        deadline = time.monotonic() + seconds
        with self._cond:
            while True:
                state = self.prompts.get(prompt_id)
                if state is not None and state.ended:
                    return True
                left = deadline - time.monotonic()
                if left <= 0 or not self.following or stop.is_set():
                    return False
                self._cond.wait(min(left, 0.5))

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            ws, self._ws, self.following = self._ws, None, False
            self._cond.notify_all()
        if ws is not None:
            ws.close()
        if self._thread is not None:
            self._thread.join(timeout=3)
