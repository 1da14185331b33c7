"""Reading a server's ``/history`` entry for ``batch --server``: whether the prompt ended, why it failed, and which
files its output nodes wrote, with each file's place in the item's folder.

The entry is untrusted: a field of another type is :class:`~.http.BadAnswer`, and the names of the outputs
(``subfolder`` / ``filename``, chosen by the server) become paths only through :func:`output_target`, which keeps
them inside the item's folder or refuses them.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

from .http import BadAnswer, printable

#: More outputs than this in one entry is not a GenesisTex workflow's answer.
MAX_OUTPUTS = 256
#: The longest file or folder name most file systems take (bytes).
MAX_NAME_BYTES = 255
#: Windows' drive prefixes ("C:") and reserved device names, refused in names too (the folder may be shared).
_DRIVE = re.compile(r"^[A-Za-z]:")
_RESERVED = re.compile(r"^(con|prn|aux|nul|com\d|lpt\d)(\..*)?$", re.IGNORECASE)


@dataclass(frozen=True)
class Output:
    """One file an output node wrote: the server's own name for it (to ask ``/view``) and where it goes."""

    filename: str
    subfolder: str
    relative: Path  # inside the item's folder


def ended(entry: dict | None) -> bool:
    status = (entry or {}).get("status") or {}
    return bool(entry) and isinstance(status, dict) and (
        status.get("completed") is True or status.get("status_str") in ("success", "error"))


def failed(entry: dict) -> bool:
    status = entry.get("status") or {}
    return not isinstance(status, dict) or status.get("status_str") == "error" or not status.get("completed", True)


def failure_text(entry: dict) -> str:
    """What the server said went wrong (printable: no terminal escapes from its message)."""
    status = entry.get("status")
    messages = status.get("messages") if isinstance(status, dict) else None
    for message in messages if isinstance(messages, list) else []:
        if not (isinstance(message, (list, tuple)) and len(message) == 2 and isinstance(message[1], dict)):
            continue
        event, data = message
        if event == "execution_error":
            text = (f"{data.get('node_type')} (node {data.get('node_id')}): {data.get('exception_type', '')}: "
                    f"{data.get('exception_message', '')}")
            return printable(text).strip()[:2000]
        if event == "execution_interrupted":
            return printable(f"interrupted on the server in {data.get('node_type')} (node {data.get('node_id')})")
    return printable(json.dumps(status, default=str))[:1000]


def _safe_name(name: str) -> bool:
    return (name not in ("", ".", "..") and len(name.encode()) <= MAX_NAME_BYTES and not _DRIVE.match(name)
            and not _RESERVED.match(name) and not name.endswith((" ", ".")))


def output_target(filename, subfolder, reserved: tuple[str, ...] = ()) -> Path:
    """Where the server's output ``subfolder/filename`` goes, relative to the item's folder: the file's base name,
    under the subfolder when every part of it is a plain folder name (else directly in the item's folder). A name
    with control characters, or with no usable base name, or one of ``reserved`` (our marker files), is refused."""
    if not isinstance(filename, str) or not isinstance(subfolder, str):
        raise BadAnswer(f"an output's name is not text ({printable(repr(filename))[:80]}, "
                        f"{printable(repr(subfolder))[:80]})")
    for text in (filename, subfolder):
        if printable(text) != text:
            raise BadAnswer(f"an output's name has control characters ({ascii(text)[:120]}); refused")
    base = re.split(r"[\\/]", filename)[-1]
    if not _safe_name(base):
        raise BadAnswer(f"an output is named {filename[:120]!r}, which has no usable file name; refused")
    folders = [p for p in re.split(r"[\\/]", subfolder) if p not in ("", ".")]
    plain = subfolder[:1] not in ("/", "\\") and all(_safe_name(p) for p in folders)
    relative = Path(*folders, base) if plain and folders else Path(base)
    if len(relative.parts) == 1 and base in reserved:
        raise BadAnswer(f"an output is named {base!r}, the name of this client's own marker file; refused")
    return relative


def outputs(entry: dict, reserved: tuple[str, ...] = ()) -> list[Output]:
    """The files the output nodes wrote (``type`` output): GLBs (``3d``) and images, each with its place in the
    item's folder (:func:`output_target`)."""
    nodes = entry.get("outputs") or {}
    if not isinstance(nodes, dict):
        raise BadAnswer(f"its history lists the outputs as a {type(nodes).__name__}, not an object")
    found: list[Output] = []
    for node in nodes.values():
        if not isinstance(node, dict):
            continue
        for key in ("3d", "images"):
            listed = node.get(key) or []
            for item in listed if isinstance(listed, list) else []:
                if isinstance(item, dict) and item.get("filename") and item.get("type", "output") == "output":
                    subfolder = item.get("subfolder") or ""
                    found.append(Output(item["filename"], subfolder,
                                        output_target(item["filename"], subfolder, reserved)))
                    if len(found) > MAX_OUTPUTS:
                        raise BadAnswer(f"its history lists more than {MAX_OUTPUTS} output files")
    return found
