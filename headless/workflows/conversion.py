"""ComfyUI workflows as data: node definitions, UI format -> API format, and checks against the definitions.

Two formats exist (both are plain JSON):

- UI format (what the graph editor saves and loads by drag-and-drop): ``{"nodes": [...], "links": [[id, from_node,
  from_slot, to_node, to_slot, type], ...], "groups": [...], "version": 0.4, ...}``. A node's widget values are a
  positional list, ``widgets_values``, in the order of its widget inputs (required, then optional), with one
  extra "control after generate" value after every ``seed``/``noise_seed`` INT.
- API format (what ``/prompt`` and the executor take): ``{"<id>": {"class_type": ..., "inputs": {name: value or
  [from_id, slot]}}}``.

Node definitions (:class:`NodeSpec`) are read from a host's ``NODE_CLASS_MAPPINGS`` (the same data the server's
``/object_info`` gives the frontend), so every check here is against the node code that will run. Changing a
workflow (overrides, loader swaps) is :mod:`.overrides`'s; finding and loading workflow files is
:mod:`.files`'s. Functions never modify their inputs.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import WorkflowError

#: Value types the frontend draws as widgets (plus every list = COMBO).
WIDGET_TYPES = ("INT", "FLOAT", "STRING", "BOOLEAN", "COMBO")
#: INT inputs that get the frontend's extra "control after generate" widget.
SEED_NAMES = ("seed", "noise_seed")
CONTROL_VALUES = ("fixed", "increment", "decrement", "randomize")
#: Nodes that exist only in the frontend (never sent to the server).
VIRTUAL_NODES = ("Note", "MarkdownNote", "Reroute", "PrimitiveNode")
MODE_MUTED, MODE_BYPASSED = 2, 4
#: The option of a GenesisTex COMBO that lists the labels earlier versions saved for its values (label -> value;
#: ``nodes/_choices.py``): the node still takes them, so the checks here accept them too.
LEGACY_VALUES_OPTION = "gtex_legacy_values"


# ---------------------------------------------------------------------------- node definitions


@dataclass(frozen=True)
class InputSpec:
    name: str
    type: str  # "INT", "IMAGE", ... or "COMBO" for lists
    options: dict
    required: bool
    choices: tuple | None = None  # COMBO values

    @property
    def legacy_values(self) -> dict:
        """{label an earlier version saved: the value it means} of a COMBO (empty for most)."""
        legacy = self.options.get(LEGACY_VALUES_OPTION)
        return legacy if isinstance(legacy, dict) else {}

    def accepts(self, value) -> bool:
        """A COMBO value the node takes: one of its values, or a label an earlier version saved for one."""
        if self.choices is None:
            return True
        try:
            return value in self.choices or value in self.legacy_values
        except TypeError:  # an unhashable value (a list or dict where a name belongs) is no label
            return False

    @property
    def is_widget(self) -> bool:
        return self.type in WIDGET_TYPES and not self.options.get("forceInput", False)

    @property
    def has_control_widget(self) -> bool:
        """True when the frontend adds a "control after generate" widget after this one."""
        return self.type == "INT" and (self.name in SEED_NAMES or bool(self.options.get("control_after_generate")))


@dataclass(frozen=True)
class NodeSpec:
    class_type: str
    inputs: tuple[InputSpec, ...]
    outputs: tuple[tuple[str, str], ...]  # (name, type)
    output_node: bool
    category: str = ""
    display_name: str = ""

    @property
    def widgets(self) -> tuple[InputSpec, ...]:
        return tuple(i for i in self.inputs if i.is_widget)

    @property
    def sockets(self) -> tuple[InputSpec, ...]:
        return tuple(i for i in self.inputs if not i.is_widget)

    def input(self, name: str) -> InputSpec | None:
        return next((i for i in self.inputs if i.name == name), None)

    def widget_value_count(self, trailing_optional: bool = True) -> int:
        """How many ``widgets_values`` a saved node has; without ``trailing_optional``, the fewest a workflow
        saved before the optional widgets at the end were added has (the frontend gives those their defaults)."""
        widgets = list(self.widgets)
        while not trailing_optional and widgets and not widgets[-1].required:
            widgets.pop()
        return sum(2 if w.has_control_widget else 1 for w in widgets)


def _input_specs(types: dict) -> tuple[InputSpec, ...]:
    """InputSpecs of an INPUT_TYPES dict (a class's, or the ``input`` of a server's ``/object_info`` entry)."""
    inputs = []
    for section in ("required", "optional"):
        for name, entry in (types.get(section) or {}).items():
            kind, opts = entry[0], (entry[1] if len(entry) > 1 and isinstance(entry[1], dict) else {})
            if isinstance(kind, (list, tuple)):
                inputs.append(InputSpec(name, "COMBO", opts, section == "required", tuple(kind)))
            else:
                choices = tuple(opts["options"]) if kind == "COMBO" and "options" in opts else None
                inputs.append(InputSpec(name, str(kind), opts, section == "required", choices))
    return tuple(inputs)


def node_spec(class_type: str, cls, display_name: str = "") -> NodeSpec:
    """The definition of one node class (V1 API)."""
    ret = tuple(str(t) if not isinstance(t, (list, tuple)) else "COMBO" for t in getattr(cls, "RETURN_TYPES", ()))
    names = tuple(getattr(cls, "RETURN_NAMES", None) or ret)
    return NodeSpec(class_type, _input_specs(cls.INPUT_TYPES()), tuple(zip(names, ret)),
                    bool(getattr(cls, "OUTPUT_NODE", False)), getattr(cls, "CATEGORY", ""), display_name)


def specs_from_object_info(info: dict) -> dict[str, NodeSpec]:
    """Node definitions as a running server describes them (``GET /object_info``)."""
    out = {}
    for ctype, d in info.items():
        ret = tuple("COMBO" if isinstance(t, (list, tuple)) else str(t) for t in d.get("output") or ())
        names = tuple(d.get("output_name") or ret)
        out[ctype] = NodeSpec(ctype, _input_specs(d.get("input") or {}), tuple(zip(names, ret)),
                              bool(d.get("output_node")), str(d.get("category", "")),
                              str(d.get("display_name") or ctype))
    return out


def check_prompt(prompt: dict, specs: dict[str, NodeSpec], values_set_later: Iterable[tuple[str, str]] = ()
                 ) -> list[str]:
    """What an API prompt asks of node definitions that they do not offer: unknown node types, inputs the node
    does not have (another plugin version), required inputs left out, COMBO values it does not list (model files
    included; a label an earlier version saved, :attr:`InputSpec.legacy_values`, counts as listed).
    ``values_set_later``: (node type, input) pairs whose value is given later (a batch's mesh per item), so not
    checked against the list. Empty when the prompt fits."""
    later = set(values_set_later)
    problems = []
    for nid, node in sorted(prompt.items()):
        ctype = node.get("class_type")
        spec = specs.get(ctype)
        if spec is None:
            problems.append(f"node {nid}: node type {ctype!r} is not installed")
            continue
        given = node.get("inputs") or {}
        for name, value in given.items():
            inp = spec.input(name)
            if inp is None:
                problems.append(f"node {nid} ({ctype}): has no input {name!r} (another version of the node)")
            elif (inp.choices is not None and not isinstance(value, list) and not inp.accepts(value)
                  and (ctype, name) not in later):
                shown = ", ".join(map(str, inp.choices[:8])) + (" ..." if len(inp.choices) > 8 else "")
                problems.append(f"node {nid} ({ctype}): {name} {value!r} is not one of its values ({shown or 'none'})")
        for inp in spec.inputs:
            if inp.required and inp.name not in given:
                problems.append(f"node {nid} ({ctype}): required input {inp.name!r} is missing (another version "
                                "of the node)")
    return problems


def node_specs(node_class_mappings: dict, display_names: dict | None = None,
               only: Iterable[str] | None = None) -> dict[str, NodeSpec]:
    """Definitions of the host's node classes (``only``: just these types, when present)."""
    wanted = set(only) if only is not None else None
    display_names = display_names or {}
    return {t: node_spec(t, c, display_names.get(t, t)) for t, c in node_class_mappings.items()
            if wanted is None or t in wanted}


def types_match(output_type: str, input_type: str) -> bool:
    """ComfyUI's link rule: equal types, '*' on either side, or comma-separated alternatives."""
    if "*" in (output_type, input_type) or output_type == input_type:
        return True
    outs, ins = set(output_type.split(",")), set(input_type.split(","))
    return bool(outs & ins)


# ---------------------------------------------------------------------------- UI format helpers


def load_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except FileNotFoundError:
        raise WorkflowError(f"workflow file not found: {path}") from None
    except json.JSONDecodeError as exc:
        raise WorkflowError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise WorkflowError(f"{path}: a workflow is a JSON object, got {type(data).__name__}")
    return data


def is_ui_format(data: dict) -> bool:
    return isinstance(data.get("nodes"), list) and "links" in data


def _node_label(node: dict) -> str:
    return f"node {node.get('id')} ({node.get('type')})"


def _widget_values(node: dict, spec: NodeSpec) -> dict[str, Any]:
    """{widget name: value} from a UI node's ``widgets_values`` (positional list, or a dict)."""
    raw = node.get("widgets_values")
    if raw is None:
        raw = []
    if isinstance(raw, dict):
        return {w.name: raw[w.name] for w in spec.widgets if w.name in raw}
    values, k = {}, 0
    for i, w in enumerate(spec.widgets):
        if k >= len(raw) and not any(later.required for later in spec.widgets[i:]):
            break  # optional widgets added after the workflow was saved: their defaults (the frontend's way)
        if k >= len(raw):
            raise WorkflowError(
                f"{_node_label(node)}: widgets_values has {len(raw)} values, the node defines "
                f"{spec.widget_value_count()} (widgets {[w.name for w in spec.widgets]}); the workflow was saved "
                "with another version of the node: re-add the node in ComfyUI and save again."
            )
        values[w.name] = raw[k]
        k += 1
        if w.has_control_widget and k < len(raw) and raw[k] in CONTROL_VALUES:
            k += 1
    return values


def _live_nodes(ui: dict) -> dict[int, dict]:
    return {int(n["id"]): n for n in ui.get("nodes", []) if n.get("mode", 0) != MODE_MUTED}


def _links(ui: dict) -> dict[int, tuple]:
    out = {}
    for link in ui.get("links", []) or []:
        if isinstance(link, dict):  # newer frontends may save links as objects
            link = [link["id"], link["origin_id"], link["origin_slot"], link["target_id"], link["target_slot"],
                    link.get("type", "*")]
        out[int(link[0])] = (int(link[1]), int(link[2]), int(link[3]), int(link[4]), str(link[5]))
    return out


def _source_of(ui_nodes: dict, links: dict, link_id: int, want_type: str, seen=()) -> tuple[int, int] | None:
    """Follow a link back through Reroute and bypassed nodes to the real (node id, slot); None when it ends at
    a PrimitiveNode or a muted node (the target's own widget value is used then)."""
    if link_id not in links:
        return None
    origin, slot = links[link_id][0], links[link_id][1]
    node = ui_nodes.get(origin)
    if node is None or origin in seen:
        return None
    if node["type"] == "PrimitiveNode":
        return None
    if node["type"] == "Reroute" or node.get("mode", 0) == MODE_BYPASSED:
        for inp in node.get("inputs", []) or []:
            if inp.get("link") is not None and (node["type"] == "Reroute" or types_match(inp.get("type", "*"),
                                                                                            want_type)):
                return _source_of(ui_nodes, links, int(inp["link"]), want_type, seen + (origin,))
        return None
    return origin, slot


#: Output-only preview nodes a headless run may leave out when the host lacks them (March 2024 has no Preview3D).
PREVIEW_ONLY_NODES = frozenset({"Preview3D"})


def ui_to_api(ui: dict, specs: dict[str, NodeSpec], left_out: list | None = None) -> dict:
    """The API-format prompt of a UI-format workflow, as the frontend's "Queue" would send it.

    Raises WorkflowError for unknown node types, widget lists that do not fit the node definition, links to
    missing nodes and missing required inputs. With ``left_out`` (a list), preview-only nodes the host lacks
    (:data:`PREVIEW_ONLY_NODES`) whose outputs feed nothing are left out and named there instead.
    """
    nodes = _live_nodes(ui)
    links = _links(ui)
    prompt = {}
    for nid, node in sorted(nodes.items()):
        ctype = node.get("type")
        if ctype in VIRTUAL_NODES or node.get("mode", 0) == MODE_BYPASSED:
            continue
        spec = specs.get(ctype)
        feeds_something = any(origin == int(nid) for origin, *_ in links.values())
        if spec is None and left_out is not None and ctype in PREVIEW_ONLY_NODES and not feeds_something:
            left_out.append(_node_label(node))
            continue
        if spec is None:
            raise WorkflowError(f"{_node_label(node)}: node type {ctype!r} is not installed in this ComfyUI "
                                "(shipped workflows use only core and GenesisTex nodes)")
        inputs: dict[str, Any] = dict(_widget_values(node, spec))
        for inp in node.get("inputs", []) or []:
            link = inp.get("link")
            if link is None:
                continue
            source = _source_of(nodes, links, int(link), inp.get("type", "*"))
            if source is None:
                continue  # primitive widget or muted source: keep the widget value
            if source[0] not in nodes:
                raise WorkflowError(f"{_node_label(node)}: input {inp.get('name')!r} links to missing node "
                                    f"{source[0]}")
            inputs[inp["name"]] = [str(source[0]), source[1]]
        missing = [i.name for i in spec.inputs if i.required and i.name not in inputs]
        if missing:
            raise WorkflowError(f"{_node_label(node)}: required inputs {missing} are not connected or set")
        entry = {"class_type": ctype, "inputs": inputs}
        if node.get("title"):
            entry["_meta"] = {"title": node["title"]}
        prompt[str(nid)] = entry
    return prompt


def check_ui_workflow(ui: dict, specs: dict[str, NodeSpec], allowed_types: Iterable[str] | None = None,
                      machine_lists: Iterable[tuple[str, str]] = ()) -> list[str]:
    """Every way ``ui`` disagrees with the node definitions, as messages (empty: it matches).

    Checks node types (against ``allowed_types`` too when given), widget counts and values (COMBO values must be
    listed or be labels an earlier version saved, except ``machine_lists`` (class, input) whose lists are the
    machine's files), that each link joins
    an existing output to an existing input of matching types and that links agree with both nodes' slot lists,
    and that every required socket is connected.
    """
    problems = []
    allowed = set(allowed_types) if allowed_types is not None else None
    machine = set(machine_lists)
    nodes = {int(n["id"]): n for n in ui.get("nodes", [])}
    links = _links(ui)
    for nid, node in sorted(nodes.items()):
        ctype = node.get("type")
        label = _node_label(node)
        if allowed is not None and ctype not in allowed:
            problems.append(f"{label}: type {ctype!r} is neither a core nor a GenesisTex node")
            continue
        if ctype in VIRTUAL_NODES:
            continue
        spec = specs.get(ctype)
        if spec is None:
            problems.append(f"{label}: unknown node type {ctype!r}")
            continue
        raw = node.get("widgets_values") or []
        if not spec.widget_value_count(trailing_optional=False) <= len(raw) <= spec.widget_value_count():
            problems.append(f"{label}: {len(raw)} widget values, the definition has {spec.widget_value_count()}")
        else:
            try:
                values = _widget_values(node, spec)
            except WorkflowError as exc:
                problems.append(str(exc))
                values = {}
            for w in spec.widgets:
                if w.name not in values and not w.required:
                    continue  # added after the workflow was saved: its default
                v = values.get(w.name)
                if w.type == "COMBO" and w.choices is not None and (ctype, w.name) not in machine \
                        and not w.accepts(v):
                    problems.append(f"{label}: {w.name}={v!r} is not one of {list(w.choices)}")
                if w.type == "INT" and not (isinstance(v, int) and not isinstance(v, bool)):
                    problems.append(f"{label}: {w.name}={v!r} is not an INT")
                if w.type == "FLOAT" and not isinstance(v, (int, float)):
                    problems.append(f"{label}: {w.name}={v!r} is not a FLOAT")
                if w.type == "BOOLEAN" and not isinstance(v, bool):
                    problems.append(f"{label}: {w.name}={v!r} is not a BOOLEAN")
                if w.type == "STRING" and not isinstance(v, str):
                    problems.append(f"{label}: {w.name}={v!r} is not a STRING")
                lo, hi = w.options.get("min"), w.options.get("max")
                if isinstance(v, (int, float)) and not isinstance(v, bool) and (
                        (lo is not None and v < lo) or (hi is not None and v > hi)):
                    problems.append(f"{label}: {w.name}={v!r} is outside [{lo}, {hi}]")
        connected = set()
        for slot, inp in enumerate(node.get("inputs", []) or []):
            ispec = spec.input(inp.get("name"))
            if ispec is None:
                problems.append(f"{label}: input {inp.get('name')!r} does not exist on {ctype}")
                continue
            if ispec.is_widget and "widget" not in inp:
                problems.append(f"{label}: widget {inp['name']!r} listed as a socket without a 'widget' entry")
            if inp.get("link") is None:
                continue
            link = links.get(int(inp["link"]))
            if link is None:
                problems.append(f"{label}: input {inp['name']!r} names link {inp['link']}, which does not exist")
                continue
            if link[2] != nid or link[3] != slot:
                problems.append(f"{label}: link {inp['link']} targets node {link[2]} slot {link[3]}, but is listed "
                                f"on slot {slot}")
            connected.add(ispec.name)
            src = nodes.get(link[0])
            if src is None:
                problems.append(f"{label}: input {inp['name']!r} comes from missing node {link[0]}")
                continue
            src_spec = specs.get(src.get("type"))
            if src_spec is None:
                continue
            if link[1] >= len(src_spec.outputs):
                problems.append(f"{label}: link {inp['link']} leaves slot {link[1]} of {_node_label(src)}, which "
                                f"has {len(src_spec.outputs)} outputs")
                continue
            out_type = src_spec.outputs[link[1]][1]
            if not types_match(out_type, ispec.type if ispec.type != "COMBO" else out_type):
                problems.append(f"{label}: input {ispec.name!r} ({ispec.type}) is fed {out_type} by "
                                f"{_node_label(src)}")
            if link[4] != out_type:
                problems.append(f"{label}: link {inp['link']} is typed {link[4]!r}, the output is {out_type!r}")
            outs = src.get("outputs") or []
            if link[1] >= len(outs) or int(inp["link"]) not in (outs[link[1]].get("links") or []):
                problems.append(f"{label}: link {inp['link']} is missing from {_node_label(src)}'s output list")
        for s in spec.sockets:
            if s.required and s.name not in connected:
                problems.append(f"{label}: required input {s.name!r} ({s.type}) is not connected")
    return problems
