"""A stand-in for ComfyUI's ``server.PromptServer`` while prompts run in this process (no HTTP, no websocket).

The executors of both supported ComfyUI generations report progress and results by sending messages to the
server; :class:`StubServer` records them (and tells listeners such as the CLI's progress bar) and has the attributes
those executors and custom node packages read or write. It is not a server: nothing listens on a port.
"""

from __future__ import annotations

from typing import Any


class StubServer:
    """Stands in for ComfyUI's ``server.PromptServer`` during execution.

    Records every ``send_sync(event, data, sid)`` in ``messages`` as
    ``(event, data, sid)`` tuples, and has the attributes that the executors
    of both ComfyUI generations read or write.
    """

    def __init__(self) -> None:
        self.client_id: str | None = None
        self.last_node_id: str | None = None
        self.last_prompt_id: str | None = None
        self.sockets_metadata: dict = {}
        self.prompt_queue = None
        self.messages: list[tuple[str, Any, Any]] = []
        #: Callables ``(event, data)`` told of every message as it is sent (e.g. the CLI's progress bar).
        self.listeners: list = []
        # Custom node packages often register HTTP routes at import time
        # (``@PromptServer.instance.routes.get(...)``); give them a table.
        try:
            from aiohttp import web

            self.routes = web.RouteTableDef()
        except ImportError:  # pragma: no cover - aiohttp is a ComfyUI requirement
            self.routes = None

    def send_sync(self, event, data, sid=None) -> None:
        self.messages.append((event, data, sid))
        for listener in list(self.listeners):
            listener(event, data)

    async def send(self, event, data, sid=None) -> None:
        self.send_sync(event, data, sid)

    def send_progress_text(self, text, node_id, sid=None) -> None:
        self.messages.append(("progress_text", {"node": node_id, "text": text}, sid))

    def queue_updated(self) -> None:
        pass

    def events(self, name: str) -> list[Any]:
        """The data of every recorded message of type ``name``."""
        return [data for event, data, _ in self.messages if event == name]
