"""A small WebSocket client (RFC 6455) on the standard library, for following a ComfyUI server's ``/ws`` messages.

Only what a listener needs: the opening handshake (with extra headers, e.g. a proxy's token), text and binary
messages in (fragmented ones joined), pings answered, a clean close. No extensions are offered, so the server
sends plain frames. The pure frame functions (:func:`encode_frame`, :func:`parse_frame`, :func:`accept_key`) are
tested on bytes; :class:`WebSocket` against real ComfyUI servers.
"""

from __future__ import annotations

import base64
import hashlib
import os
import socket
import ssl
import struct
import urllib.parse

#: RFC 6455's GUID for the Sec-WebSocket-Accept answer.
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
#: Frame opcodes.
CONTINUATION, TEXT, BINARY, CLOSE, PING, PONG = 0x0, 0x1, 0x2, 0x8, 0x9, 0xA
#: The largest message accepted (a preview image is well under this); a bigger one closes the connection.
MAX_MESSAGE_BYTES = 64 * 1024 * 1024


class WebSocketError(ConnectionError):
    """The handshake was refused or the connection broke or closed."""


def accept_key(key: str) -> str:
    """The Sec-WebSocket-Accept value a server must answer to the client's Sec-WebSocket-Key ``key``."""
    return base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()


def encode_frame(opcode: int, payload: bytes, mask: bytes | None = None, fin: bool = True) -> bytes:
    """One frame; clients must mask (``mask``: 4 bytes; random when None), servers must not (``mask=b""``)."""
    if mask is None:
        mask = os.urandom(4)
    if len(mask) not in (0, 4):
        raise ValueError(f"a frame mask is 4 bytes (or none), got {len(mask)}")
    head = bytes([(0x80 if fin else 0) | opcode])
    bit = 0x80 if mask else 0
    n = len(payload)
    if n < 126:
        head += bytes([bit | n])
    elif n < 1 << 16:
        head += bytes([bit | 126]) + struct.pack(">H", n)
    else:
        head += bytes([bit | 127]) + struct.pack(">Q", n)
    if not mask:
        return head + payload
    return head + mask + _unmask(payload, mask)


def _unmask(data: bytes, mask: bytes) -> bytes:
    n = len(data)
    key = (mask * (n // 4 + 1))[:n]
    return (int.from_bytes(data, "big") ^ int.from_bytes(key, "big")).to_bytes(n, "big") if n else b""


def parse_frame(buf: bytes | bytearray) -> tuple[bool, int, bytes, int] | None:
    """The first whole frame in ``buf``: ``(fin, opcode, payload, bytes used)``, or None while it is incomplete.
    A masked frame is unmasked."""
    if len(buf) < 2:
        return None
    fin, opcode = bool(buf[0] & 0x80), buf[0] & 0x0F
    masked, n = bool(buf[1] & 0x80), buf[1] & 0x7F
    pos = 2
    if n == 126:
        if len(buf) < 4:
            return None
        n, pos = struct.unpack(">H", bytes(buf[2:4]))[0], 4
    elif n == 127:
        if len(buf) < 10:
            return None
        n, pos = struct.unpack(">Q", bytes(buf[2:10]))[0], 10
    if n > MAX_MESSAGE_BYTES:
        raise WebSocketError(f"a frame of {n} bytes is more than this client takes ({MAX_MESSAGE_BYTES})")
    mask = b""
    if masked:
        if len(buf) < pos + 4:
            return None
        mask, pos = bytes(buf[pos:pos + 4]), pos + 4
    if len(buf) < pos + n:
        return None
    payload = bytes(buf[pos:pos + n])
    return fin, opcode, (_unmask(payload, mask) if mask else payload), pos + n


class WebSocket:
    """A client connection: ``recv()`` returns the next ``(opcode, message)`` (TEXT or BINARY)."""

    def __init__(self, url: str, headers: dict | None = None, timeout: float = 10.0):
        parts = urllib.parse.urlsplit(url)
        if parts.scheme not in ("ws", "wss"):
            raise WebSocketError(f"{url}: a WebSocket address starts with ws:// or wss://")
        port = parts.port or (443 if parts.scheme == "wss" else 80)
        host = parts.hostname or ""
        sock = socket.create_connection((host, port), timeout=timeout)
        try:
            if parts.scheme == "wss":
                sock = ssl.create_default_context().wrap_socket(sock, server_hostname=host)
            key = base64.b64encode(os.urandom(16)).decode()
            target = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
            lines = [f"GET {target} HTTP/1.1", f"Host: {parts.netloc}", "Upgrade: websocket",
                     "Connection: Upgrade", f"Sec-WebSocket-Key: {key}", "Sec-WebSocket-Version: 13"]
            lines += [f"{k}: {v}" for k, v in (headers or {}).items()]
            sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
            self._buf = bytearray()
            head = self._read_head(sock)
            status, _, rest = head.partition("\r\n")
            fields = {k.strip().lower(): v.strip() for k, _, v in
                      (line.partition(":") for line in rest.split("\r\n") if line)}
            if status.split(" ")[1:2] != ["101"]:
                raise WebSocketError(f"{parts.netloc}{parts.path}: the server answered {status!r}, not 101 "
                                     "Switching Protocols")
            if fields.get("sec-websocket-accept") != accept_key(key):
                raise WebSocketError(f"{parts.netloc}{parts.path}: the handshake answer does not match")
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self.closed = False
        self._parts: list[bytes] = []  # a fragmented message being read
        self._kind: int | None = None

    def _read_head(self, sock) -> str:
        while b"\r\n\r\n" not in self._buf:
            chunk = sock.recv(4096)
            if not chunk:
                raise WebSocketError("the server closed the connection during the handshake")
            self._buf += chunk
            if len(self._buf) > 65536:
                raise WebSocketError("the handshake answer is too long")
        head, _, rest = bytes(self._buf).partition(b"\r\n\r\n")
        self._buf = bytearray(rest)
        return head.decode("latin-1")

    def settimeout(self, seconds: float | None) -> None:
        self._sock.settimeout(seconds)

    def _frame(self) -> tuple[bool, int, bytes]:
        while True:
            found = parse_frame(self._buf)
            if found is not None:
                fin, opcode, payload, used = found
                del self._buf[:used]
                return fin, opcode, payload
            chunk = self._sock.recv(65536)  # socket.timeout propagates: the caller decides
            if not chunk:
                self.closed = True
                raise WebSocketError("the server closed the connection")
            self._buf += chunk

    def recv(self) -> tuple[int, bytes]:
        """The next whole message; raises WebSocketError when the connection ends (and socket.timeout when the
        socket's timeout passes first: call again, a message begun is kept)."""
        parts, kind = self._parts, self._kind
        while True:
            fin, opcode, payload = self._frame()
            if opcode == PING:
                self._sock.sendall(encode_frame(PONG, payload))
                continue
            if opcode == PONG:
                continue
            if opcode == CLOSE:
                self.close()
                raise WebSocketError("the server closed the connection")
            if opcode != CONTINUATION:
                kind = self._kind = opcode
            parts.append(payload)
            if sum(map(len, parts)) > MAX_MESSAGE_BYTES:
                self.close()
                raise WebSocketError("a message larger than this client takes")
            if fin and kind is not None:
                message = b"".join(parts)
                parts.clear()
                self._kind = None
                return kind, message

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self._sock.sendall(encode_frame(CLOSE, struct.pack(">H", 1000)))
        except OSError:
            pass
        try:
            self._sock.close()
        except OSError:
            pass
