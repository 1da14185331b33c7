"""The client of running ComfyUI servers: ``batch --server`` runs a batch's items on them over ComfyUI's own HTTP
API and ``/ws`` socket (standard library only; everything a server answers is untrusted).

- ``dispatcher``: ``RemoteBatch``, worker threads per server slot that upload, queue, follow and fetch each item
  with the in-process batch's publishing and markers.
- ``servers``: the server list (``parse_servers``), the checks before anything is queued, the mesh upload.
- ``http``: ``Server``, one server's HTTP API (capped reads, same-origin redirects, headers never printed).
- ``answers``: reading a ``/history`` entry: ended, failed and why, the outputs to fetch (safe names).
- ``events``: ``ServerEvents``, following a server's ``/ws`` messages (progress, the end of a prompt).
- ``websocket``: a small standard-library WebSocket client.
"""

from .dispatcher import RemoteBatch
from .http import Server, ServerDown
from .servers import parse_servers

__all__ = ["RemoteBatch", "Server", "ServerDown", "parse_servers"]
