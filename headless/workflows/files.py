"""Workflow files: the shipped ones' folder, a name or path resolved to a file, and a file in either format loaded
as an API prompt checked against node definitions (a host's, or a server's ``/object_info``).

A workflow is named by its path or, for a shipped one, by its name (``genesistex_paper_sd15``). The UI workflows
are ``workflows/*.json`` in this package (what ComfyUI's template browser lists); their API twins are in
``workflows/api/``, below it, so the browser does not list them as templates. Converting the UI format is
:mod:`.conversion`'s; the shipped workflows' definitions in code are :mod:`.shipped`'s.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import RunError, WorkflowError
from . import conversion
from . import shipped as shipped_variants

#: The plugin package (the repository root).
PACKAGE_ROOT = Path(__file__).resolve().parents[2]
#: The UI workflows (what ComfyUI's template browser lists: ``workflows/*.json``); their API twins are in ``api/``
#: below it, so the browser does not list them as templates.
WORKFLOWS_DIR = PACKAGE_ROOT / "workflows"


def shipped_workflows() -> list[tuple[str, Path, str]]:
    """(name, UI file, title) of every shipped workflow."""
    return [(n, WORKFLOWS_DIR / f"{n}.json", v.title) for n, v in shipped_variants.VARIANTS.items()]


def resolve_workflow(name_or_path: str) -> Path:
    """A workflow file path, or the UI file of a shipped workflow (``genesistex_paper_sd15``)."""
    path = Path(name_or_path).expanduser()
    if path.is_file():
        return path
    candidate = WORKFLOWS_DIR / f"{name_or_path}.json"
    if "/" not in name_or_path and candidate.is_file():
        return candidate
    names = ", ".join(n for n, _, _ in shipped_workflows())
    raise RunError(f"workflow not found: {name_or_path} (not a file; shipped workflows are: {names})")


def load_prompt(name_or_path: str, host) -> dict:
    """The API prompt of a workflow file in either format, checked against the host's node definitions."""
    return prompt_for_specs(name_or_path, conversion.node_specs(host.node_class_mappings))


def prompt_for_specs(name_or_path: str, specs: dict) -> dict:
    """The API prompt of a workflow file in either format for these node definitions (a host's, or a server's
    ``/object_info``)."""
    path = resolve_workflow(name_or_path)
    data = conversion.load_json(path)
    if conversion.is_ui_format(data):
        left_out: list[str] = []
        try:
            prompt = conversion.ui_to_api(data, specs, left_out)
        except WorkflowError as exc:
            raise RunError(f"{path}: {exc}") from None
        for label in left_out:
            sys.stderr.write(f"note: {label} is not in this ComfyUI; left out (it only previews the GLB)\n")
        return prompt
    if not data or not all(isinstance(v, dict) and "class_type" in v for v in data.values()):
        raise RunError(f"{path}: neither a UI workflow (no 'nodes'/'links') nor an API prompt (entries need "
                       "'class_type' and 'inputs'); save it from ComfyUI with Save or Export (API)")
    unknown = sorted({v["class_type"] for v in data.values() if v["class_type"] not in specs})
    if unknown:
        raise RunError(f"{path}: node types {unknown} are not installed in this ComfyUI")
    return data
