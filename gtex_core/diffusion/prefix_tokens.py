"""The tokens ComfyUI users put in a save node's ``filename_prefix``, expanded the way core save nodes do.

- ``%date:FORMAT%``: the frontend's date format (``yyyy``, ``yy``, ``MM``, ``M``, ``dd``, ``d``, ``hh``/``HH``,
  ``h``, ``mm``, ``m``, ``ss``, ``s``); ``%date%`` alone is ``yyyyMMddhhmmss``.
- ``%year%``, ``%month%``, ``%day%``, ``%hour%``, ``%minute%``, ``%second%``, ``%width%``, ``%height%``: the
  host's own (``folder_paths.get_save_image_path``).
- ``%Node name.widget%``: a widget's value of another node, found by its "Node name for S&R" property (which is its
  type unless renamed) or, in API prompts without a workflow, by its type.

The frontend expands these only for core save nodes, so a custom node has to; a token that names no node or
widget is an error that says which, not a file named after the token.
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Callable

from ..errors import GTexError


class PrefixTokenError(GTexError):
    """A ``%...%`` token in filename_prefix that cannot be expanded; the message names it."""


_TOKEN = re.compile(r"%([^%]+)%")
_DATE_PARTS = re.compile(r"yyyy|yy|MM|M|dd|d|hh|HH|h|mm|m|ss|s")


def format_date(fmt: str, now: datetime.datetime) -> str:
    """``fmt`` in the frontend's notation (``yyyy-MM-dd``) applied to ``now``."""
    parts = {"yyyy": f"{now.year:04d}", "yy": f"{now.year % 100:02d}", "MM": f"{now.month:02d}",
             "M": str(now.month), "dd": f"{now.day:02d}", "d": str(now.day), "hh": f"{now.hour:02d}",
             "HH": f"{now.hour:02d}", "h": str(now.hour), "mm": f"{now.minute:02d}", "m": str(now.minute),
             "ss": f"{now.second:02d}", "s": str(now.second)}
    return _DATE_PARTS.sub(lambda m: parts[m.group(0)], fmt)


def expand_prefix(prefix: str, now: datetime.datetime, width: int | None = None, height: int | None = None,
                  widget_value: Callable[[str, str], object] | None = None) -> str:
    """``prefix`` with every ``%...%`` token replaced.

    Args:
        now: the time the date tokens show.
        width, height: the saved texture's size (``%width%``/``%height%``); None: refused when used.
        widget_value: ``(node name, widget) -> value`` or None when there is no such node or widget; None: only
            checks the form of such tokens (at validation, before the prompt is known) and puts ``x`` in.
    """
    simple = {"year": f"{now.year:04d}", "month": f"{now.month:02d}", "day": f"{now.day:02d}",
              "hour": f"{now.hour:02d}", "minute": f"{now.minute:02d}", "second": f"{now.second:02d}"}

    def replace(m: re.Match) -> str:
        token = m.group(1)
        if token == "date":
            return format_date("yyyyMMddhhmmss", now)
        if token.startswith("date:"):
            return format_date(token[5:], now)
        if token in simple:
            return simple[token]
        if token in ("width", "height"):
            size = width if token == "width" else height
            if size is None:
                raise PrefixTokenError(f"filename_prefix: %{token}% is not known here")
            return str(size)
        node, sep, widget = token.rpartition(".")
        if not sep or not node or not widget:
            raise PrefixTokenError(
                f"filename_prefix: unknown token %{token}%; use %date:yyyy-MM-dd%, %year% ... %second%, "
                "%width%, %height% or %Node name.widget%")
        if widget_value is None:
            return "x"
        value = widget_value(node, widget)
        if value is None:
            raise PrefixTokenError(f"filename_prefix: %{token}%: no node named '{node}' with a widget '{widget}' "
                                   "in this workflow (the name is the node's 'Node name for S&R' property)")
        return str(value)

    return _TOKEN.sub(replace, prefix)


def prompt_widget_lookup(prompt: dict | None, workflow: dict | None) -> Callable[[str, str], object]:
    """``(node name, widget) -> value`` over an API prompt: nodes are named by the UI workflow's "Node name for S&R"
    property where one is given, else by their type; linked inputs (lists) have no widget value."""
    names: dict[str, str] = {}
    for node in (workflow or {}).get("nodes", []) if isinstance(workflow, dict) else []:
        if isinstance(node, dict):
            name = (node.get("properties") or {}).get("Node name for S&R")
            if isinstance(name, str):
                names[str(node.get("id"))] = name

    def lookup(name: str, widget: str):
        for node_id, node in (prompt or {}).items():
            if names.get(str(node_id), node.get("class_type")) == name:
                value = node.get("inputs", {}).get(widget)
                if value is not None and not isinstance(value, list):
                    return value
        return None

    return lookup
