"""The CLI's progress display: :class:`ProgressPrinter`, a listener on the stub server's messages.

On a terminal it keeps one line up to date (node k of n, the sampler's step bar); elsewhere (a log file, a pipe) it
writes one line per node. It only formats what the executor reports; it never changes a run.
"""

from __future__ import annotations

import sys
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
