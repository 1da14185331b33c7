"""Running API-format prompts in the host: validation, execution and what a run produced (:class:`PromptResult`).

Prompts are validated with the host's own validator and executed by its own ``execution.PromptExecutor``, built
and called the way :mod:`.host_api` read from the host; what an executor leaves behind (its events, UI outputs and
cached node outputs, stored differently by each ComfyUI generation) is read back here.
:class:`~.host.Host`'s ``validate_prompt`` and ``run_prompt`` call these functions; this module does not start or
configure a host (see :mod:`.host`).
"""

from __future__ import annotations

import copy
import sys
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from ..errors import HarnessError, PromptExecutionError, PromptValidationError
from .host_api import resolve_awaitable

#: The client id put in ``extra_data`` so that the executor sends its events
#: (``executing``, ``executed``, ``execution_error`` ...) to the stub server.
CLIENT_ID = "gtex-harness"


def is_gtex_error(type_name: str) -> bool:
    """Whether ``type_name`` (an executor error's ``exception_type``, ``module.Class``) names a GTexError subclass.

    The host loads the plugin under a module name of its own, so the class is looked up in ``sys.modules`` and
    recognised by the name of its base; an unknown type is not a GTexError.
    """
    module, _, name = str(type_name).rpartition(".")
    cls = getattr(sys.modules.get(module), name, None)
    return isinstance(cls, type) and any(base.__name__ == "GTexError" for base in cls.__mro__)


# ---------------------------------------------------------------------------- results


@dataclass
class PromptResult:
    """What one :meth:`Host.run_prompt` call produced.

    - ``outputs``: the UI outputs per node id, as in ComfyUI's history
      (e.g. ``outputs["9"]["images"] == [{"filename": ..., "subfolder": ...,
      "type": "output"}]``).
    - ``success``: the executor's success flag.
    - ``errors``: the data dicts of ``execution_error``/``execution_interrupted``
      messages (keys ``node_id``, ``node_type``, ``exception_message``,
      ``exception_type``, ``traceback``...).
    - ``messages``: every ``(event, data, sid)`` the stub server received.
    - ``progress``: every progress-bar update ``(value, total)`` seen.
    - ``executor``: the ``execution.PromptExecutor`` (for anything else).
    """

    prompt_id: str
    prompt: dict
    success: bool
    outputs: dict
    errors: list
    messages: list
    progress: list
    executor: Any
    _node_output_data: Any = field(repr=False, default=None)
    #: the run stopped through the host's interrupt (Cancel in the UI, Ctrl-C in the CLI), not on an error
    interrupted: bool = False

    def node_output_data(self, node_id: str) -> list | None:
        """The raw cached output of ``node_id``: one list per output slot, each
        holding one value per (list-)execution of the node; None if the node
        did not run."""
        return self._node_output_data(str(node_id))

    def output(self, node_id: str, slot: int = 0) -> Any:
        """The Python value that ``node_id`` returned in output ``slot``.

        For the usual node (not a list node) this is exactly what its function
        returned, e.g. the IMAGE tensor of VAEDecode or the MODEL of a loader.
        """
        values = self.output_list(node_id, slot)
        if len(values) != 1:
            raise HarnessError(
                f"node {node_id} slot {slot} has {len(values)} values (list node?); use output_list()"
            )
        return values[0]

    def output_list(self, node_id: str, slot: int = 0) -> list:
        """All values of output ``slot`` of ``node_id`` (list-executed nodes give several)."""
        data = self.node_output_data(node_id)
        if data is None:
            raise HarnessError(f"node {node_id} has no cached output (did it run? errors: {self.error_summary()})")
        if slot >= len(data):
            raise HarnessError(f"node {node_id} has {len(data)} outputs, no slot {slot}")
        return list(data[slot])

    def ui_images(self, node_id: str) -> list[dict]:
        """The ``images`` entries of an output node's UI dict (SaveImage, PreviewImage)."""
        return list(self.outputs.get(str(node_id), {}).get("images", []))

    def error_summary(self, brief_gtex_errors: bool = False) -> str:
        """The errors, one paragraph per failed node: type, message and the node's traceback.

        ``brief_gtex_errors``: a GTexError (raised on purpose; its message says what to fix) gets one line, its
        class name and message, without the traceback; other exceptions keep theirs.
        """
        if not self.errors:
            return "none"
        parts = []
        for e in self.errors:
            kind = e.get("exception_type", "")
            head = f"node {e.get('node_id')} ({e.get('node_type')}): "
            if brief_gtex_errors and is_gtex_error(kind):
                parts.append(f"{head}{kind.rpartition('.')[2]}: {e.get('exception_message', '')}")
                continue
            tb = "".join(e.get("traceback", []) or [])
            parts.append(f"{head}{kind}: {e.get('exception_message', '')}\n{tb}")
        return "\n".join(parts)

    def raise_for_error(self) -> PromptResult:
        """Raise PromptExecutionError if the prompt did not run to the end."""
        if not self.success or self.errors:
            raise PromptExecutionError(f"prompt {self.prompt_id} failed:\n{self.error_summary()}", self)
        return self


# ---------------------------------------------------------------------------- validation and execution


def validate_prompt(host, prompt: dict, prompt_id: str | None = None) -> list[str]:
    """Validate an API-format prompt with ``host``'s own validator.

    Returns the output node ids to execute; raises PromptValidationError when any output node fails validation.
    The prompt is not modified (a deep copy is validated).
    """
    prompt = copy.deepcopy(prompt)
    prompt_id = prompt_id or uuid.uuid4().hex
    # The March 2024 validator raises a bare KeyError on unknown class types.
    for node_id, node in prompt.items():
        if not isinstance(node, dict) or "class_type" not in node:
            raise PromptValidationError(f"node {node_id!r} has no class_type")
        if node["class_type"] not in host.nodes.NODE_CLASS_MAPPINGS:
            raise PromptValidationError(
                f"node {node_id!r}: unknown class_type {node['class_type']!r} (package not loaded?)"
            )
    result = host.api.validate_prompt(prompt_id, prompt)
    ok, error, good_outputs, node_errors = result[:4]
    # The host runs the valid outputs and drops the rest (the UI marks them); run headless, a dropped output
    # (an export whose filename_prefix is bad) would finish "successfully" without its file, so it is an error.
    if not ok or node_errors:
        raise PromptValidationError(_format_validation_error(error, node_errors), error, node_errors)
    return [str(o) for o in good_outputs]


def run_prompt(
    host,
    prompt: dict,
    *,
    prompt_id: str | None = None,
    outputs: Iterable[str] | None = None,
    extra_data: dict | None = None,
    fresh_executor: bool = True,
    check: bool = True,
    validate: bool = True,
) -> PromptResult:
    """Validate and execute an API-format prompt in ``host``; see :meth:`Host.run_prompt`."""
    prompt_id = prompt_id or uuid.uuid4().hex
    if not validate and outputs is None:
        raise ValueError("run_prompt(validate=False) needs the node ids to run (outputs)")
    good_outputs = validate_prompt(host, prompt, prompt_id) if validate else []
    to_run = [str(o) for o in outputs] if outputs is not None else good_outputs
    prompt = copy.deepcopy(prompt)
    data = {"client_id": CLIENT_ID}
    data.update(extra_data or {})

    executor = host.executor(fresh=fresh_executor)
    n_messages, n_progress = len(host.server.messages), len(host.progress)
    host.server.last_prompt_id = prompt_id
    try:
        resolve_awaitable(executor.execute(prompt, prompt_id, data, to_run))
    finally:
        host.api.restore_core_functions()

    status = list(getattr(executor, "status_messages", []))
    messages = host.server.messages[n_messages:]
    events = [(ev, d) for ev, d in status] or [(ev, d) for ev, d, _ in messages]  # very old executors: the server's
    errors = [d for ev, d in events if ev in ("execution_error", "execution_interrupted")]
    result = PromptResult(
        prompt_id=prompt_id,
        prompt=prompt,
        success=bool(getattr(executor, "success", not errors)),
        outputs=_ui_outputs(executor),
        errors=errors,
        messages=messages,
        progress=host.progress[n_progress:],
        executor=executor,
        _node_output_data=lambda node_id: _cached_output(executor, node_id),
        interrupted=any(ev == "execution_interrupted" for ev, _ in events),
    )
    if check:
        result.raise_for_error()
    return result


def _format_validation_error(error: Any, node_errors: Any) -> str:
    lines = ["prompt failed validation"]
    if isinstance(error, dict):
        lines[0] += f": {error.get('message', '')}"
        if error.get("details"):
            lines.append(f"  {error['details']}")
    elif error:
        lines.append(f"  {error}")
    for node_id, info in (node_errors or {}).items():
        for reason in info.get("errors", []):
            lines.append(
                f"  node {node_id} ({info.get('class_type')}): {reason.get('message')}: {reason.get('details')}"
            )
    return "\n".join(lines)


def _ui_outputs(executor) -> dict:
    """UI outputs per node: ``history_result["outputs"]`` (2024-08+) or ``outputs_ui``."""
    history = getattr(executor, "history_result", None)
    if isinstance(history, dict) and "outputs" in history:
        return dict(history["outputs"])
    return dict(getattr(executor, "outputs_ui", {}) or {})


def _cached_output(executor, node_id: str):
    """A node's output data from the executor: ``caches.outputs`` (v0.3.x) or ``outputs`` (March 2024)."""
    caches = getattr(executor, "caches", None)
    if caches is not None:
        value = caches.outputs.get(node_id)
        # v0.3.75 caches CacheEntry(ui=..., outputs=...), a NamedTuple: its outputs are the node's slots
        if value is not None and "outputs" in getattr(type(value), "_fields", ()):
            value = value.outputs
        return value
    return getattr(executor, "outputs", {}).get(node_id)
