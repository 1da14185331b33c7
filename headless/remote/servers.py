"""The servers of ``batch --server``: the ``--server`` / ``--servers-file`` / ``--server-header`` list, the check
that every server can run the workflow before anything is queued (node types, inputs, model files: its
``/object_info``), and the upload of an item's mesh with its companions into a content-addressed folder there."""

from __future__ import annotations

import collections
import urllib.error
from pathlib import Path

from ..errors import RunError
from ..runs import MESH_SUFFIXES, mesh_files
from ..workflows import check_prompt, specs_from_object_info
from .http import ItemFailed, Server, ServerDown, check_header, printable

__all__ = ["REMOTE_MESHES", "NotComfyUI", "check_servers", "node_specs", "parse_servers", "upload_mesh"]

#: Where uploaded meshes go on a server, under its input folder (content-addressed, as the CLI's staging).
REMOTE_MESHES = "3d/genesistex_remote"


class NotComfyUI(Exception):
    """What answers at the address is not a ComfyUI server we can use; the message says what it answered."""


def node_specs(server: Server) -> dict:
    """The server's node definitions (``/object_info``), checked: NotComfyUI when it does not answer, answers
    something else than ComfyUI's node definitions, or more than this client takes."""
    try:
        info = server.get_object("/object_info", "GET /object_info", timeout=60)
        return specs_from_object_info(info)
    except (ServerDown, ItemFailed) as exc:
        raise NotComfyUI(f"{server.name}: not a ComfyUI server we can use ({printable(str(exc))[:300]})") from None
    except urllib.error.HTTPError as exc:
        raise NotComfyUI(f"{server.name}: not a ComfyUI server we can use (GET /object_info answered "
                         f"{exc.code})") from None
    except (AttributeError, TypeError, ValueError, KeyError):  # node definitions of another shape
        raise NotComfyUI(f"{server.name}: not a ComfyUI server we can use (its /object_info does not hold "
                         "ComfyUI's node definitions)") from None


def check_servers(servers: list[Server], prompt: dict) -> dict[str, dict]:
    """Every server answers and can run ``prompt`` (node types, inputs, COMBO values such as model files); the
    RunError names each server and what it lacks. Returns each server's node definitions (by url)."""
    problems, specs = [], {}
    for s in servers:
        try:
            specs[s.url] = node_specs(s)
        except NotComfyUI as exc:
            problems.append(str(exc))
            continue
        found = check_prompt(prompt, specs[s.url], [("GTexLoadMesh", "mesh_file")])  # uploaded per item
        if any("GTex" in p for p in found if "is not installed" in p):
            found.insert(0, "GenesisTex nodes are missing: install ComfyUI-GenesisTex there and restart it")
        elif any("another version" in p for p in found):
            found.insert(0, "its GenesisTex nodes are another version than this one: update both to the same")
        problems += [f"{s.name}: {p}" for p in found]
    if problems:
        raise RunError("servers that cannot run this batch (nothing was queued):\n  " + "\n  ".join(problems))
    return specs


# ---------------------------------------------------------------------------------------------------- items


def upload_mesh(server: Server, mesh: Path) -> str:
    """The mesh and the companions inside its folder, uploaded into a content-addressed folder on the server;
    returns the mesh's path relative to the server's input folder (what GTexLoadMesh takes)."""
    src = Path(mesh).resolve()
    if src.suffix.lower() not in MESH_SUFFIXES or not src.is_file():
        raise ItemFailed(f"{src}: not a mesh file ({', '.join(MESH_SUFFIXES)})")
    digest, files = mesh_files(src)
    folder = f"{REMOTE_MESHES}/{digest}"
    stored = ""
    for f in files:
        rel_parent = f.relative_to(src.parent).parent.as_posix()
        path = server.upload(f, folder if rel_parent == "." else f"{folder}/{rel_parent}")
        if f == src:
            stored = path
    return stored



def parse_servers(urls: list[str], servers_file: str | None, headers: list[str]) -> list[Server]:
    """Servers from ``--server URL`` (repeatable) and ``--servers-file`` (one URL per line, # comments), with the
    ``--server-header 'Name: value'`` headers; duplicates are refused."""
    all_urls = list(urls or [])
    if servers_file:
        path = Path(servers_file).expanduser()
        if not path.is_file():
            raise RunError(f"--servers-file: file not found: {path}")
        for line in path.read_text(encoding="utf-8-sig").splitlines():
            line = line.split("#", 1)[0].strip()
            if line:
                all_urls.append(line)
    parsed = {}
    for h in headers or []:
        name, sep, value = h.partition(":")
        if not sep or not name.strip():
            raise RunError("--server-header must look like 'Name: value' (the value is not shown here)")
        check_header(name.strip(), value.strip(" \t"))
        parsed[name.strip()] = value.strip()
    servers = [Server(u, parsed) for u in all_urls]
    seen = collections.Counter(s.url for s in servers)
    dupes = sorted(u for u, n in seen.items() if n > 1)
    if dupes:
        raise RunError(f"--server: {dupes} given more than once")
    return servers
