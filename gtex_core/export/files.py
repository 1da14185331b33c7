"""The export's files: safe names, claimed never to overwrite, and the painting sidecar.

Files are written under an output folder only, with a ComfyUI-style counter (``prefix_00001_.glb``); an existing
file is never overwritten (the final name is claimed atomically with a hard link) and a crash mid-write leaves no
partial file under the final name (:func:`validate_prefix`, :func:`_claim`). What goes into the files is
:mod:`.route`'s.

Beside the GLB an export can write a small JSON sidecar, ``prefix_00001_.genesistex.json`` (same counter, same
never-overwrite rule), recording how the texture was painted: the texture size and the camera sets of the painting
stages (sampling first, then inpainting), so a quality report can rebuild the coverage without the workflow
(:func:`sidecar_data`, :func:`read_sidecar`)::

    {"format": "genesistex-export", "version": 1, "texture_size": [T, T],
     "painting_cameras": [{"stage": "sampling", "name": "paper", "width": 512, "height": 512,
                           "views": [[0.0, 0.0], [0.0, 90.0], ...], "projection": "perspective",
                           "fov": 40.0, "distance": 0.0, "ortho_half_height": 1.1}, ...]}
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import LOGGER_NAME
from ..errors import GTexError
from ..render.cameras import CameraSet, make_camera_set

log = logging.getLogger(LOGGER_NAME)


SIDECAR_EXT = "genesistex.json"


SIDECAR_FORMAT = "genesistex-export"


SIDECAR_VERSION = 1


class ExportError(GTexError):
    """Invalid export request; the message names the input and the fix."""


#: Longest file name part of a prefix: 255 bytes less the counter and the longest suffix (``_00001_.genesistex.json``).
NAME_BYTES = 200


#: The longest name an export appends to the file name part of a prefix (the sidecar's; the counter can grow).
_LONGEST_SUFFIX = f"_00001_.{SIDECAR_EXT}"


#: Linux's limits where ``os.pathconf`` cannot tell: bytes per path component, and per path (with its final NUL).
NAME_MAX, PATH_MAX = 255, 4096


_RESERVED_NAMES = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)), *(f"LPT{i}" for i in range(1, 10))}


def _fs_limit(folder: str | None, key: str, default: int) -> int:
    """``os.pathconf`` of the nearest existing folder at or above ``folder`` (``PC_NAME_MAX``, ``PC_PATH_MAX``),
    else ``default`` (no folder, no ``pathconf`` on this platform, or no limit it can tell)."""
    if folder is None or not hasattr(os, "pathconf"):
        return default
    probe = os.path.abspath(folder)
    while not os.path.isdir(probe) and os.path.dirname(probe) != probe:
        probe = os.path.dirname(probe)
    try:
        value = os.pathconf(probe, key)
    except (OSError, ValueError):
        return default
    return int(value) if value and value > 0 else default


def mtl_safe_name(name: str) -> str:
    """``name`` as an MTL/OBJ file reference reads back the same everywhere: one token (whitespace becomes ``_``;
    readers that split ``map_Kd`` lines at whitespace take ``my mesh -x`` for the option ``-x``) that does not
    start with ``-`` (read as an option)."""
    safe = re.sub(r"\s", "_", name)
    return "_" + safe if safe.startswith("-") else safe


def validate_prefix(filename_prefix: str, output_dir: str | None = None) -> tuple[str, str]:
    """Split a ``filename_prefix`` like ``"GenesisTex/duck"`` into (subfolder, name), refusing anything that could
    leave the output folder (absolute paths, drive letters, ``..``) or is empty, and names a file system cannot
    take: a component longer than it takes, or (under ``output_dir``, or alone when that is not known) paths
    longer than ``PC_PATH_MAX`` (else 4096 bytes), so the export fails here, before any work and before any folder
    is made, not with a raw OSError after the whole pipeline."""
    if not isinstance(filename_prefix, str) or not filename_prefix.strip():
        raise ExportError("filename_prefix is empty; give a name such as 'GenesisTex/mesh'.")
    p = filename_prefix.strip().replace("\\", "/")
    if p.startswith("/") or re.match(r"^[A-Za-z]:", p) or p.startswith("~"):
        raise ExportError(
            f"filename_prefix '{filename_prefix}' is an absolute path; give a path relative to ComfyUI's output "
            "folder such as 'GenesisTex/mesh'."
        )
    parts = [s for s in p.split("/") if s not in ("", ".")]
    if any(s == ".." for s in parts):
        raise ExportError(
            f"filename_prefix '{filename_prefix}' contains '..'; exports stay inside ComfyUI's output folder. "
            "Use a relative path without '..'."
        )
    if not parts:
        raise ExportError(f"filename_prefix '{filename_prefix}' names no file; give a name such as 'mesh'.")
    bad = [s for s in parts if re.search(r'[<>:"|?*\x00-\x1f]', s)]
    if bad:
        raise ExportError(f"filename_prefix '{filename_prefix}' has characters not allowed in file names: {bad[0]!r}")
    folder = None if output_dir is None else os.path.join(os.path.abspath(output_dir), *parts[:-1])
    name_max = _fs_limit(folder, "PC_NAME_MAX", NAME_MAX)
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        limit = min(NAME_BYTES, name_max - len(_LONGEST_SUFFIX) - 1) if last else name_max
        if len(part.encode("utf-8")) > limit:
            raise ExportError(f"filename_prefix: '{part[:40]}...' is {len(part.encode('utf-8'))} bytes long; file "
                              f"systems take {name_max} per name"
                              + (" and the counter and suffix need the rest" if last else "")
                              + f": keep it to {limit} bytes.")
        if part.split(".")[0].upper() in _RESERVED_NAMES or part.endswith((".", " ")):
            raise ExportError(f"filename_prefix: '{part}' is a name Windows cannot use (a reserved device name, "
                              "or a trailing dot or space); choose another.")
    # the longest path an export writes: the sidecar (or the OBJ's MTL/PNG, one byte longer for a leading '-')
    path_max = _fs_limit(folder, "PC_PATH_MAX", PATH_MAX)
    stem = "/".join(parts[:-1] + [mtl_safe_name(parts[-1])])
    longest = os.path.join(os.path.abspath(output_dir), stem) if output_dir is not None else stem
    need = len((longest + _LONGEST_SUFFIX).encode("utf-8")) + 1  # the path's final NUL counts
    if need > path_max:
        prefix_bytes = len("/".join(parts).encode("utf-8"))
        room = prefix_bytes - (need - path_max)
        where = "" if output_dir is None else f" under the output folder {os.path.abspath(output_dir)}"
        raise ExportError(f"filename_prefix is {prefix_bytes} bytes long ({len(parts)} names), which makes paths of "
                          f"{need - 1} bytes{where}; the file system takes at most {path_max - 1} bytes per path: "
                          f"shorten the prefix to at most {max(room, 0)} bytes (fewer or shorter folders).")
    return "/".join(parts[:-1]), parts[-1]


@dataclass(frozen=True)
class ExportResult:
    """Paths of written files, absolute and relative to the output folder (forward slashes), and what the GLB
    export did with the user's file (written back, or rebuilt and what that dropped)."""

    paths: tuple[str, ...]
    relative: tuple[str, ...]
    subfolder: str
    filenames: tuple[str, ...]
    report: str = ""


def _inside(root: str, path: str) -> bool:
    root = os.path.realpath(root)
    return os.path.commonpath([root, os.path.realpath(path)]) == root


def _next_counter(folder: str, *names: str) -> int:
    """One more than the highest counter of any file named ``<name>_NNNNN_.*`` for any of ``names``."""
    pats = [re.compile(re.escape(name) + r"_(\d+)_\.") for name in dict.fromkeys(names)]
    best = 0
    for f in os.listdir(folder):
        for pat in pats:
            m = pat.match(f)
            if m:
                best = max(best, int(m.group(1)))
    return best + 1


def _file_mode() -> int:
    """The mode ``open()`` would give a new file under the process umask (0644 for the usual 022)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _claim(folder: str, name: str, payloads: dict[str, bytes],
           stems: dict[str, str] | None = None) -> tuple[int, list[str]]:
    """Write ``payloads`` (extension -> bytes) as ``name_NNNNN_.<ext>`` (``stems[ext]`` instead of ``name`` where
    given) with one counter for all, never replacing an existing file. Each file is written to a temp file first and
    hard-linked to its final name; the files get the umask's mode like any file the host writes (``mkstemp`` alone
    would leave them 0600)."""
    stems = stems or {}
    counter = _next_counter(folder, name, *stems.values())
    mode = _file_mode()
    while True:
        written: list[str] = []
        temps: list[str] = []
        try:
            for data in payloads.values():
                fd, tmp = tempfile.mkstemp(prefix=".gtex-", suffix=".part", dir=folder)
                temps.append(tmp)
                os.fchmod(fd, mode)
                with os.fdopen(fd, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            for (ext, _), tmp in zip(payloads.items(), temps):
                final = os.path.join(folder, f"{stems.get(ext, name)}_{counter:05}_.{ext}")
                os.link(tmp, final)  # fails if the name exists: no overwrite, even under a race
                written.append(final)
            return counter, written
        except FileExistsError:
            for f in written:  # we created these moments ago under the clashing counter
                os.unlink(f)
            counter += 1
        finally:
            for tmp in temps:
                if os.path.exists(tmp):
                    os.unlink(tmp)


def texture_to_png(texture: torch.Tensor) -> bytes:
    """(T, T, 3) float in [0, 1] -> PNG bytes (row 0 of the tensor is the top row of the image, v = 1)."""
    from PIL import Image

    arr = (texture.detach().cpu().float().clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(arr, "RGB").save(buf, format="PNG")
    return buf.getvalue()


def read_glb_metadata(path: str) -> dict:
    """``asset.extras`` of a GLB file ({} when it has none); raises :class:`ExportError` for a file that is not GLB."""
    with open(path, "rb") as fh:
        head = fh.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            raise ExportError(f"{path} is not a GLB file")
        length = int.from_bytes(head[12:16], "little")
        if head[16:20] != b"JSON":
            raise ExportError(f"{path}: the first GLB chunk is not JSON")
        tree = json.loads(fh.read(length))
    extras = tree.get("asset", {}).get("extras")
    return extras if isinstance(extras, dict) else {}


@dataclass(frozen=True)
class ExportSidecar:
    """What an export recorded beside its GLB.

    Attributes:
        texture_size: (height, width) of the exported texture.
        painting_cameras: (stage, camera set) of the painting stages, sampling first; empty when the exporter did
            not know them.
    """

    texture_size: tuple[int, int]
    painting_cameras: tuple[tuple[str, CameraSet], ...]


def _camera_record(stage: str, cameras: CameraSet) -> dict:
    settings = cameras.settings or cameras.with_views(cameras.views).settings
    assert settings is not None  # with_views always records the settings it used
    return {"stage": str(stage), "name": cameras.name, "width": cameras.width, "height": cameras.height,
            "views": [[float(e), float(a)] for e, a in cameras.views], "projection": settings.projection,
            "fov": settings.fov, "distance": settings.distance, "ortho_half_height": settings.ortho_half_height}


def sidecar_data(texture_size: tuple[int, int], painting_cameras=()) -> dict:
    """The sidecar of an export (JSON-ready): the (height, width) texture size and the (stage, camera set) pairs
    of the painting stages, sampling first."""
    return {"format": SIDECAR_FORMAT, "version": SIDECAR_VERSION,
            "texture_size": [int(texture_size[0]), int(texture_size[1])],
            "painting_cameras": [_camera_record(stage, cams) for stage, cams in painting_cameras]}


def _sidecar_bytes(data: dict) -> bytes:
    return (json.dumps(data, indent=1) + "\n").encode()


def sidecar_path(glb_path) -> Path:
    """``<dir>/<stem>.genesistex.json`` beside ``<dir>/<stem>.glb``."""
    glb = Path(glb_path)
    return glb.with_name(f"{glb.stem}.{SIDECAR_EXT}")


def read_sidecar(glb_path) -> ExportSidecar | None:
    """The sidecar written beside ``glb_path``, or None when there is none (GLBs from older exports or other
    tools). A sidecar that exists but cannot be read raises :class:`ExportError`."""
    path = sidecar_path(glb_path)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if data.get("format") != SIDECAR_FORMAT or int(data.get("version", 0)) > SIDECAR_VERSION:
            raise ValueError(f"format {data.get('format')!r} version {data.get('version')!r}")
        cams = tuple((str(r["stage"]), make_camera_set([tuple(v) for v in r["views"]], int(r["width"]),
                                                       int(r["height"]), r["projection"], float(r["fov"]),
                                                       float(r["distance"]), float(r["ortho_half_height"]),
                                                       r["name"]))
                     for r in data.get("painting_cameras", []))
        h, w = data["texture_size"]
    except (ValueError, KeyError, TypeError) as exc:
        raise ExportError(f"{path} is not a GenesisTex export sidecar this version reads ({exc}); delete it to "
                          "measure the GLB without it") from None
    return ExportSidecar((int(h), int(w)), cams)
