"""Workflows as data: files in the UI and API formats, their checks against node definitions, the changes a run
makes to them, and building them in code (the shipped workflows, the tests' prompts).

- ``conversion``: node definitions (``NodeSpec``), UI format -> API format, checks against the definitions.
- ``files``: the shipped workflows' folder; a name or path resolved to a file and loaded as an API prompt.
- ``overrides``: the ``run``/``batch`` overrides, LoRA insertion, tiny-model loader swaps on API prompts.
- ``api_prompt``: ``PromptBuilder``, API-format prompts from node definitions (defaults filled in), in code.
- ``builder``: ``GraphBuilder``, laid-out UI-format workflows from node definitions.
- ``shipped``: the shipped workflows in code (``scripts/make_workflows.py`` writes ``workflows/``).

Nothing here imports ComfyUI: node definitions come from a host's ``NODE_CLASS_MAPPINGS`` or a server's
``/object_info``.
"""

from . import shipped
from .api_prompt import Output, PromptBuilder
from .conversion import (
    LEGACY_VALUES_OPTION,
    VIRTUAL_NODES,
    check_prompt,
    check_ui_workflow,
    node_specs,
    specs_from_object_info,
    ui_to_api,
)
from .files import WORKFLOWS_DIR, load_prompt, prompt_for_specs, shipped_workflows
from .overrides import (
    Overrides,
    apply_overrides,
    guess_arch,
    model_files_needed,
    prompt_text,
    swap_loaders,
    swap_loaders_ui,
)

__all__ = [
    "LEGACY_VALUES_OPTION", "VIRTUAL_NODES", "WORKFLOWS_DIR", "Output", "Overrides", "PromptBuilder",
    "apply_overrides", "check_prompt", "check_ui_workflow", "guess_arch", "load_prompt", "model_files_needed",
    "node_specs", "prompt_for_specs", "prompt_text", "shipped", "shipped_workflows", "specs_from_object_info",
    "swap_loaders", "swap_loaders_ui", "ui_to_api",
]
