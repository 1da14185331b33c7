"""Build API-format prompts (the ``/prompt`` body) from node definitions, in code.

A node gets only the inputs the caller sets; every other widget takes its default from the node's own
``INPUT_TYPES`` (a COMBO without a default its first choice), so a prompt built here keeps working when a node
gains a widget. Unknown inputs, missing required sockets and values outside a widget's choices are refused at
``add`` time, naming the node and the input. The tests build their graphs with it; :mod:`.builder` is the
UI-format (laid-out) counterpart for the shipped workflows.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from ..errors import WorkflowError
from .conversion import NodeSpec, node_specs


@dataclass(frozen=True)
class Output:
    """One output of a node in the prompt, to connect to another node's input."""

    node_id: str
    slot: int

    def link(self) -> list:
        return [self.node_id, self.slot]


@dataclass(frozen=True)
class Node:
    """A node added to a :class:`PromptBuilder`; ``node[k]`` / ``node.out(name)`` are its outputs."""

    node_id: str
    spec: NodeSpec

    def __getitem__(self, slot: int) -> Output:
        if not 0 <= slot < len(self.spec.outputs):
            raise WorkflowError(f"{self.spec.class_type} has {len(self.spec.outputs)} outputs, not slot {slot}")
        return Output(self.node_id, slot)

    def out(self, name: str) -> Output:
        names = [n for n, _ in self.spec.outputs]
        if name not in names:
            raise WorkflowError(f"{self.spec.class_type} has no output {name!r} (outputs {names})")
        return Output(self.node_id, names.index(name))


class PromptBuilder:
    """An API-format prompt under construction: ``add`` nodes, then ``prompt()`` (a fresh dict each time)."""

    def __init__(self, specs: dict[str, NodeSpec]):
        self.specs = specs
        self._nodes: dict[str, dict] = {}

    @classmethod
    def for_nodes(cls, node_class_mappings: dict) -> PromptBuilder:
        """A builder for the node classes of a host (``host.node_class_mappings``)."""
        return cls(node_specs(node_class_mappings))

    def add(self, node_id: str, class_type: str, **inputs) -> Node:
        """Add ``class_type`` as ``node_id``; inputs are widget values or :class:`Output` / :class:`Node`
        (its output 0) links. Returns the node (outputs by index or name)."""
        spec = self.specs.get(class_type)
        if spec is None:
            raise WorkflowError(f"node type {class_type!r} is not defined on this host")
        if node_id in self._nodes:
            raise WorkflowError(f"node id {node_id!r} is used twice")
        unknown = [k for k in inputs if spec.input(k) is None]
        if unknown:
            raise WorkflowError(f"{class_type} has no inputs {unknown} (inputs {[i.name for i in spec.inputs]})")
        values: dict = {}
        for item in spec.inputs:
            if item.name in inputs:
                values[item.name] = self._value(class_type, item, inputs[item.name])
            elif item.is_widget and "default" in item.options:
                values[item.name] = copy.deepcopy(item.options["default"])
            elif item.is_widget and item.type == "COMBO" and item.choices:
                values[item.name] = item.choices[0]
            elif item.required:
                kind = "a value" if item.is_widget else f"a {item.type} link"
                raise WorkflowError(f"{class_type}.{item.name} is required and has no default; give {kind}")
        self._nodes[node_id] = {"class_type": class_type, "inputs": values}
        return Node(node_id, spec)

    @staticmethod
    def _value(class_type: str, item, value):
        if isinstance(value, Node):
            value = value[0]
        if isinstance(value, Output):
            return value.link()
        if item.type == "COMBO" and item.choices and value not in item.choices:
            raise WorkflowError(f"{class_type}.{item.name}: {value!r} is not one of {list(item.choices)}")
        return value

    def set(self, node: Node | str, **inputs) -> None:
        """Change inputs of a node already added (same checks as ``add``)."""
        node_id = node.node_id if isinstance(node, Node) else node
        entry = self._nodes[node_id]
        spec = self.specs[entry["class_type"]]
        for name, value in inputs.items():
            item = spec.input(name)
            if item is None:
                raise WorkflowError(f"{spec.class_type} has no input {name!r}")
            entry["inputs"][name] = self._value(spec.class_type, item, value)

    def prompt(self) -> dict:
        """The API-format prompt ``{node_id: {"class_type", "inputs"}}`` (a deep copy)."""
        return copy.deepcopy(self._nodes)
