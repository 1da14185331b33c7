"""The standard-library WebSocket client the server batch follows ``/ws`` with: frames, handshake, a live loopback
peer that fragments, pings and closes."""

from __future__ import annotations

import socket
import threading

import pytest

from comfyui_genesistex.headless.remote import websocket as wsm
from comfyui_genesistex.headless.runs import BatchBoard


class TestFrames:
    def test_rfc_handshake_example(self):
        # RFC 6455 section 1.3
        assert wsm.accept_key("dGhlIHNhbXBsZSBub25jZQ==") == "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="

    @pytest.mark.parametrize("size", [0, 1, 125, 126, 65535, 65536, 200_000])
    def test_round_trip_masked_and_plain(self, size):
        payload = bytes(range(256)) * (size // 256) + bytes(range(size % 256))
        for mask in (b"\x01\x02\x03\x04", b""):
            frame = wsm.encode_frame(wsm.BINARY, payload, mask)
            fin, opcode, got, used = wsm.parse_frame(frame + b"tail")
            assert (fin, opcode, got, used) == (True, wsm.BINARY, payload, len(frame))
        assert wsm.encode_frame(wsm.TEXT, b"x" * size, b"\x01\x02\x03\x04")[1] & 0x80  # a client's frame is masked

    def test_length_encodings(self):
        assert wsm.encode_frame(wsm.TEXT, b"a" * 125, b"")[1] == 125
        assert wsm.encode_frame(wsm.TEXT, b"a" * 126, b"")[1:4] == bytes([126, 0, 126])
        assert wsm.encode_frame(wsm.TEXT, b"a" * 65536, b"")[1] == 127

    def test_incomplete_frames_wait_for_more(self):
        frame = wsm.encode_frame(wsm.TEXT, b"hello world" * 20, b"\x09\x08\x07\x06")
        for cut in range(len(frame)):
            assert wsm.parse_frame(frame[:cut]) is None

    def test_a_frame_larger_than_the_limit_is_refused(self):
        head = bytes([0x82, 127]) + (wsm.MAX_MESSAGE_BYTES + 1).to_bytes(8, "big")
        with pytest.raises(wsm.WebSocketError, match="more than this client takes"):
            wsm.parse_frame(head)

    def test_bad_mask_length(self):
        with pytest.raises(ValueError, match="4 bytes"):
            wsm.encode_frame(wsm.TEXT, b"x", b"\x01")


def _peer(behaviour):
    """A loopback server that answers one handshake and then runs ``behaviour(conn, frames_in)``."""
    listener = socket.create_server(("127.0.0.1", 0))
    received: list[tuple[int, bytes]] = []
    seen_headers: list[str] = []

    def serve():
        conn, _ = listener.accept()
        with conn:
            head = b""
            while b"\r\n\r\n" not in head:
                head += conn.recv(4096)
            text = head.decode()
            seen_headers.append(text)
            key = next(line.split(":", 1)[1].strip() for line in text.split("\r\n")
                       if line.lower().startswith("sec-websocket-key"))
            conn.sendall(("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          f"Sec-WebSocket-Accept: {wsm.accept_key(key)}\r\n\r\n").encode())
            behaviour(conn, received)
        listener.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return f"ws://127.0.0.1:{listener.getsockname()[1]}/ws?clientId=abc", received, seen_headers, thread


def _read_frames(conn, n):
    buf, frames = b"", []
    while len(frames) < n:
        found = wsm.parse_frame(buf)
        if found is None:
            buf += conn.recv(4096)
            continue
        _, opcode, payload, used = found
        frames.append((opcode, payload))
        buf = buf[used:]
    return frames


class TestWebSocket:
    def test_fragments_pings_and_close(self):
        def behaviour(conn, received):
            conn.sendall(wsm.encode_frame(wsm.TEXT, b'{"type": "sta', b"", fin=False))
            conn.sendall(wsm.encode_frame(wsm.PING, b"are you there", b""))  # between fragments, as allowed
            conn.sendall(wsm.encode_frame(wsm.CONTINUATION, b'tus"}', b""))
            conn.sendall(wsm.encode_frame(wsm.BINARY, b"\x00\x01preview", b""))
            received.extend(_read_frames(conn, 1))  # the pong
            conn.sendall(wsm.encode_frame(wsm.CLOSE, b"\x03\xe8", b""))
            received.extend(_read_frames(conn, 1))  # the client's close

        url, received, headers, thread = _peer(behaviour)
        ws = wsm.WebSocket(url, {"Authorization": "Bearer t"})
        assert ws.recv() == (wsm.TEXT, b'{"type": "status"}')
        assert ws.recv() == (wsm.BINARY, b"\x00\x01preview")
        with pytest.raises(wsm.WebSocketError, match="closed"):
            ws.recv()
        thread.join(5)
        assert received == [(wsm.PONG, b"are you there"), (wsm.CLOSE, b"\x03\xe8")]
        assert "GET /ws?clientId=abc HTTP/1.1" in headers[0] and "Authorization: Bearer t" in headers[0]

    def test_a_refused_upgrade_names_the_answer(self):
        listener = socket.create_server(("127.0.0.1", 0))

        def serve():
            conn, _ = listener.accept()
            with conn:
                conn.recv(4096)
                conn.sendall(b"HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\n\r\n")
            listener.close()

        threading.Thread(target=serve, daemon=True).start()
        with pytest.raises(wsm.WebSocketError, match="404 Not Found"):
            wsm.WebSocket(f"ws://127.0.0.1:{listener.getsockname()[1]}/ws")

    def test_only_ws_addresses(self):
        with pytest.raises(wsm.WebSocketError, match="ws:// or wss://"):
            wsm.WebSocket("http://127.0.0.1:1/ws")


class TestBatchBoard:
    def test_lines_per_slot_and_overall(self):
        lines = BatchBoard.render([("http://a:8188", "item 1/6 k1: sampler 5/10", 0.5),
                                   ("http://bb:8188", "idle", None)], "1/6 done", width=10)
        assert lines == ["http://a:8188   item 1/6 k1: sampler 5/10 [#####-----]",
                         "http://bb:8188  idle",
                         "1/6 done"]

    def test_log_lines_only_when_not_a_terminal(self):
        import io

        out = io.StringIO()
        board = BatchBoard(out)
        board.show([("a", "busy", 0.3)], "0/1 done")
        board.log("[a] item 1/1 k: queued")
        board.close()
        assert out.getvalue() == "[a] item 1/1 k: queued\n"

    def test_terminal_board_stays_below_the_log(self):
        import io

        class Tty(io.StringIO):
            def isatty(self):
                return True

        out = Tty()
        board = BatchBoard(out, interval=0)
        board.show([("a", "busy", None)], "0/1 done")
        board.log("queued")
        text = out.getvalue()
        # drawn, then erased (2 lines up, clear), the log line, the board again
        assert text == "a  busy\n0/1 done\n\x1b[2F\x1b[Jqueued\na  busy\n0/1 done\n"
