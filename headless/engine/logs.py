"""Log records around ComfyUI calls: collecting them (:class:`LogCapture`) and holding back ones reported otherwise.

ComfyUI reports import failures and node exceptions only through the root logger; the host collects those records
to put them into its own errors, and the CLI holds back the executor's node-exception records, whose content it
prints itself as one error line. This is not a logging setup: it never configures handlers or levels for good.
"""

from __future__ import annotations

import contextlib
import logging
from pathlib import Path


class LogCapture(logging.Handler):
    """Collects formatted log records while active (ComfyUI logs import failures)."""

    def __init__(self) -> None:
        super().__init__(level=logging.DEBUG)
        self.lines: list[str] = []
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.lines.append(self.format(record))
        except Exception:  # pragma: no cover - never break the host over logging
            pass

    @contextlib.contextmanager
    def active(self, exclusive: bool = False):
        """Capture root-logger records; ``exclusive`` also hides them from
        the other handlers (expected noise, reported by the caller instead)."""
        root = logging.getLogger()
        saved_handlers, saved_level = list(root.handlers), root.level
        if exclusive:
            for h in saved_handlers:
                root.removeHandler(h)
            root.setLevel(logging.DEBUG)
        root.addHandler(self)
        try:
            yield self
        finally:
            root.removeHandler(self)
            if exclusive:
                root.setLevel(saved_level)
                for h in saved_handlers:
                    root.addHandler(h)

    def text(self) -> str:
        return "\n".join(self.lines)


@contextlib.contextmanager
def errors_held_back(source_file: str | Path):
    """While active, drop the root logger's ERROR (and worse) records logged from ``source_file``.

    Used around a prompt run with the host's ``execution.py``: its executor logs every node exception with the
    full traceback ("!!! Exception during processing !!!"); the caller reports the same error itself. Records
    from anywhere else, and warnings from that file, pass as usual.
    """
    path = str(Path(source_file).resolve())

    def keep(record: logging.LogRecord) -> bool:
        if record.levelno < logging.ERROR:
            return True
        try:
            return str(Path(record.pathname).resolve()) != path
        except (OSError, ValueError):  # pragma: no cover - an odd pathname is never ours
            return True

    root = logging.getLogger()
    root.addFilter(keep)
    try:
        yield
    finally:
        root.removeFilter(keep)
