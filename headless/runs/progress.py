"""The CLI's progress display: :class:`ProgressPrinter`, a listener on the stub server's messages.

On a terminal it keeps one line up to date (node k of n, the sampler's step bar); elsewhere (a log file, a pipe) it
writes one line per node. It only formats what the executor reports; it never changes a run.
"""

from __future__ import annotations

import sys
import threading
import time


class ProgressPrinter:
    """A one-line progress bar on a terminal (a line per node elsewhere): node k of n, and step progress."""

    def __init__(self, stream=None, width: int = 24):
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.prompt: dict = {}
        self.done = 0
        self.label = ""
        self.t0 = time.perf_counter()

    def start(self, prompt: dict, label: str = "") -> None:
        self.prompt, self.done, self.label, self.t0 = prompt, 0, label, time.perf_counter()

    def _node(self, node_id) -> str:
        node = self.prompt.get(str(node_id), {})
        title = node.get("_meta", {}).get("title")
        return title or node.get("class_type", str(node_id))

    def __call__(self, event: str, data) -> None:
        if not isinstance(data, dict):
            return
        total = max(1, len(self.prompt))
        head = f"{self.label + ' ' if self.label else ''}[{min(self.done, total)}/{total}]"
        if event == "executing" and data.get("node") is not None:
            self.done += 1
            head = f"{self.label + ' ' if self.label else ''}[{min(self.done, total)}/{total}]"
            self._write(f"{head} {self._node(data['node'])}", newline=not self.tty)
        elif event == "progress" and self.tty and data.get("max"):
            frac = min(1.0, float(data["value"]) / float(data["max"]))
            bar = "#" * int(frac * self.width) + "-" * (self.width - int(frac * self.width))
            self._write(f"{head} {self._node(data.get('node'))} [{bar}] {data['value']}/{data['max']}")
        elif event == "executing" and data.get("node") is None:
            self._write(f"{head} done in {time.perf_counter() - self.t0:.1f} s", newline=True)

    def _write(self, text: str, newline: bool = False) -> None:
        if self.tty:
            self.stream.write("\r\x1b[2K" + text + ("\n" if newline else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


class BatchBoard:
    """The server batch's display. On a terminal: a line per server slot (its item, the node running there, a step
    bar) and an overall line, kept at the bottom while the log lines (queued, done, failed) scroll above; elsewhere
    (a log file, a pipe) only the log lines. Redraws at most every ``interval`` seconds."""

    def __init__(self, stream=None, width: int = 20, interval: float = 0.2):
        self.stream = stream or sys.stderr
        self.width, self.interval = width, interval
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._drawn = 0  # board lines now on the screen
        self._last = 0.0
        self._lines: list[str] = []
        self._lock = threading.Lock()  # workers and socket listeners write from their own threads

    @staticmethod
    def render(slots: list[tuple[str, str, float | None]], overall: str, width: int = 20) -> list[str]:
        """The board's lines: ``slots`` as (slot name, what it does, step fraction or None), then ``overall``."""
        pad = max((len(name) for name, _, _ in slots), default=0)
        lines = []
        for name, text, fraction in slots:
            bar = ""
            if fraction is not None:
                filled = int(min(1.0, max(0.0, fraction)) * width)
                bar = " [" + "#" * filled + "-" * (width - filled) + "]"
            lines.append(f"{name.ljust(pad)}  {text}{bar}")
        lines.append(overall)
        return lines

    def show(self, slots: list[tuple[str, str, float | None]], overall: str) -> None:
        with self._lock:
            self._lines = self.render(slots, overall, self.width)
            now = time.perf_counter()
            if not self.tty or now - self._last < self.interval:
                return
            self._last = now
            self._redraw()

    def log(self, text: str) -> None:
        with self._lock:
            if not self.tty:
                self.stream.write(text + "\n")
                self.stream.flush()
                return
            self._erase()
            self.stream.write(text + "\n")
            self._redraw()

    def _erase(self) -> None:
        if self._drawn:
            self.stream.write(f"\x1b[{self._drawn}F\x1b[J")  # up to the board's first line, clear below
            self._drawn = 0

    def _redraw(self) -> None:
        self._erase()
        for line in self._lines:
            self.stream.write(line + "\n")
        self._drawn = len(self._lines)
        self.stream.flush()

    def close(self) -> None:
        """Leave the final board on a terminal (nothing elsewhere)."""
        with self._lock:
            if self.tty and self._lines:
                self._redraw()
                self._drawn = 0
