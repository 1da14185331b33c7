"""The headless layer's error classes, all :class:`~comfyui_genesistex.gtex_core.errors.GTexError` subclasses.

One place for every error the engine, the runs and the workflow checks raise on purpose, so the CLI catches one
type (``GTexError``) and prints the message, which names what to fix. ``HarnessError`` and ``RunError`` keep
``RuntimeError`` as a second base, as they had before ``GTexError`` existed. This module raises nothing itself.
"""

from __future__ import annotations

from typing import Any

from ..gtex_core.errors import GTexError


class HarnessError(GTexError, RuntimeError):
    """Base class of the engine's own errors (no ComfyUI, a failed load, a bad prompt, a bad option)."""


class HostNotFoundError(HarnessError):
    """No ComfyUI folder where the harness looked."""


class HostLoadError(HarnessError):
    """ComfyUI, its builtin nodes or a custom node package failed to load."""


class HostUnsupportedError(HostLoadError):
    """A ComfyUI too old or too new for the engine to drive; the message names its version and the supported range."""


class PromptValidationError(HarnessError):
    """``execution.validate_prompt`` rejected the prompt.

    ``error`` is ComfyUI's top-level error dict, ``node_errors`` maps node id
    to ``{"errors": [...], "class_type": ...}``.
    """

    def __init__(self, message: str, error: Any = None, node_errors: Any = None):
        super().__init__(message)
        self.error = error
        self.node_errors = node_errors or {}


class PromptExecutionError(HarnessError):
    """A node raised while the prompt ran; ``result`` is the PromptResult."""

    def __init__(self, message: str, result: Any):
        super().__init__(message)
        self.result = result


class RunError(GTexError, RuntimeError):
    """A command-line run that cannot start or did not finish; the message says what to fix."""


class RunInterrupted(RunError):
    """The user stopped a run (Ctrl-C); what it had written was removed, finished runs and batch items are kept."""


class WorkflowError(GTexError):
    """A workflow that cannot run: the message names the node (id and type) and what to fix."""
