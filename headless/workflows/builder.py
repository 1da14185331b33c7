"""Build UI-format workflows (laid out, grouped, titled) from node definitions, in code.

The shipped workflows are written by ``scripts/make_workflows.py`` with this builder, so every widget list and
socket list comes from the node definitions of the host it runs on, never typed by hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import WorkflowError
from .conversion import NodeSpec, ui_to_api

NODE_WIDTH = 340
COLUMN_GAP = 80
ROW_GAP = 40
GROUP_PAD = 40
TITLE_H = 30
SLOT_H = 22
WIDGET_H = 26
MULTILINE_H = 90
IMAGE_NODE_H = 300
IMAGE_OUTPUT_NODES = ("PreviewImage", "SaveImage")


@dataclass
class BuiltNode:
    id: int
    class_type: str
    spec: NodeSpec | None
    data: dict = field(default_factory=dict)

    def out(self, name_or_slot) -> tuple[BuiltNode, int]:
        """An output slot, by name or index, to link from."""
        if isinstance(name_or_slot, int):
            return self, name_or_slot
        names = [n for n, _ in self.spec.outputs]
        types = [t for _, t in self.spec.outputs]
        for pool in (names, types):
            if name_or_slot in pool:
                return self, pool.index(name_or_slot)
        raise WorkflowError(f"{self.class_type} has no output {name_or_slot!r} (outputs {names})")


class GraphBuilder:
    """Nodes are placed in columns (x) and stacked (y); groups frame given nodes."""

    def __init__(self, specs: dict[str, NodeSpec]):
        self.specs = specs
        self.nodes: list[BuiltNode] = []
        self.links: list[list] = []
        self.groups: list[dict] = []
        self._column_bottom: dict[int, float] = {}
        self.origin_y = 0.0

    # -- nodes

    def _size(self, spec: NodeSpec, widgets_shown: int, multiline: int) -> list[float]:
        slots = max(len(spec.sockets), len(spec.outputs), 1)
        return [NODE_WIDTH, TITLE_H + slots * SLOT_H + widgets_shown * WIDGET_H + multiline * MULTILINE_H + 16]

    def _place(self, column: int, height: float) -> list[float]:
        x = column * (NODE_WIDTH + COLUMN_GAP)
        y = self._column_bottom.get(column, self.origin_y)
        self._column_bottom[column] = y + height + ROW_GAP
        return [x, y]

    def skip(self, column: int, height: float) -> None:
        """Leave vertical room in a column (e.g. between groups)."""
        self._column_bottom[column] = self._column_bottom.get(column, self.origin_y) + height

    def align_columns(self, columns, extra: float = 0.0) -> None:
        """Start the next nodes of these columns at the same height (below the lowest of them)."""
        y = max(self._column_bottom.get(c, self.origin_y) for c in columns) + extra
        for c in columns:
            self._column_bottom[c] = y

    def add(self, class_type: str, column: int, *, title: str | None = None, widgets: dict | None = None,
            inputs: dict | None = None, color: str | None = None, properties: dict | None = None) -> BuiltNode:
        spec = self.specs.get(class_type)
        if spec is None:
            raise WorkflowError(f"node type {class_type!r} is not defined on this host")
        widgets = dict(widgets or {})
        inputs = dict(inputs or {})
        unknown = [k for k in list(widgets) + list(inputs) if spec.input(k) is None]
        if unknown:
            raise WorkflowError(f"{class_type} has no inputs {unknown}")
        node = BuiltNode(len(self.nodes) + 1, class_type, spec)
        values = []
        for w in spec.widgets:
            if w.name in widgets:
                v = widgets.pop(w.name)
            elif "default" in w.options:
                v = w.options["default"]
            elif w.type == "COMBO" and w.choices:
                v = w.choices[0]
            else:
                raise WorkflowError(f"{class_type}.{w.name} has no default; give a value")
            values.append(v)
            if w.has_control_widget:
                values.append("fixed")
        shown = len(values) - sum(1 for w in spec.widgets if w.name in inputs)
        multiline = sum(1 for w in spec.widgets if w.options.get("multiline") and w.name not in inputs)
        size = self._size(spec, shown, multiline)
        if class_type in IMAGE_OUTPUT_NODES:  # room for the image previews that appear after a run
            size[1] = max(size[1], IMAGE_NODE_H)
        sockets = [{"name": s.name, "type": s.type, "link": None} for s in spec.sockets]
        for w in spec.widgets:  # widgets fed by a link become sockets ("converted widgets")
            if w.name in inputs:
                sockets.append({"name": w.name, "type": w.type, "link": None, "widget": {"name": w.name}})
        node.data = {
            "id": node.id, "type": class_type, "pos": self._place(column, size[1]), "size": size,
            "flags": {}, "order": 0, "mode": 0, "inputs": sockets,
            "outputs": [{"name": n, "type": t, "links": [], "slot_index": i}
                        for i, (n, t) in enumerate(spec.outputs)],
            "properties": {"Node name for S&R": class_type, **(properties or {})}, "widgets_values": values,
        }
        if title:
            node.data["title"] = title
        if color:
            node.data["color"] = color
        self.nodes.append(node)
        for name, (src, slot) in ((k, v if isinstance(v, tuple) else v.out(0)) for k, v in inputs.items()):
            self.link(src, slot, node, name)
        return node

    def note(self, column: int, title: str, text: str, height: float = 260) -> BuiltNode:
        node = BuiltNode(len(self.nodes) + 1, "Note", None)
        node.data = {"id": node.id, "type": "Note", "pos": self._place(column, height), "size": [NODE_WIDTH, height],
                     "flags": {}, "order": 0, "mode": 0, "inputs": [], "outputs": [], "title": title,
                     "properties": {"text": ""}, "widgets_values": [text], "color": "#432", "bgcolor": "#653"}
        self.nodes.append(node)
        return node

    def link(self, src: BuiltNode, slot, dst: BuiltNode, input_name: str) -> None:
        src, slot = src.out(slot)
        sockets = dst.data["inputs"]
        idx = next((i for i, s in enumerate(sockets) if s["name"] == input_name), None)
        if idx is None:
            raise WorkflowError(f"{dst.class_type} has no socket {input_name!r}")
        out_type = src.spec.outputs[slot][1]
        link_id = len(self.links) + 1
        self.links.append([link_id, src.id, slot, dst.id, idx, out_type])
        sockets[idx]["link"] = link_id
        src.data["outputs"][slot]["links"].append(link_id)

    # -- groups

    def group(self, title: str, members: list[BuiltNode], color: str = "#3f789e") -> None:
        x0 = min(m.data["pos"][0] for m in members) - GROUP_PAD / 2
        y0 = min(m.data["pos"][1] for m in members) - GROUP_PAD - TITLE_H
        x1 = max(m.data["pos"][0] + m.data["size"][0] for m in members) + GROUP_PAD / 2
        y1 = max(m.data["pos"][1] + m.data["size"][1] for m in members) + GROUP_PAD / 2
        self.groups.append({"title": title, "bounding": [x0, y0, x1 - x0, y1 - y0], "color": color,
                            "font_size": 24, "flags": {}})

    # -- output

    def _orders(self) -> dict[int, int]:
        deps = {n.id: set() for n in self.nodes}
        for _, src, _, dst, _, _ in self.links:
            deps[dst].add(src)
        order, done = {}, set()
        while len(done) < len(deps):
            ready = sorted(n for n in deps if n not in done and deps[n] <= done)
            if not ready:
                raise WorkflowError("the graph has a cycle")
            for n in ready:
                order[n] = len(order)
                done.add(n)
        return order

    def ui(self, title: str = "") -> dict:
        order = self._orders()
        nodes = []
        for n in self.nodes:
            d = dict(n.data)
            d["order"] = order[n.id]
            d["outputs"] = [dict(o, links=o["links"] or None) for o in d["outputs"]]
            nodes.append(d)
        return {
            "last_node_id": len(self.nodes), "last_link_id": len(self.links), "nodes": nodes,
            "links": [list(link) for link in self.links], "groups": list(self.groups), "config": {},
            "extra": {"ds": {"scale": 0.6, "offset": [80, 120]}, "genesistex_title": title}, "version": 0.4,
        }

    def api(self) -> dict:
        return ui_to_api(self.ui(), self.specs)
