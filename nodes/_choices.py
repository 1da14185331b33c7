"""COMBO inputs whose values are names, not sentences: what a workflow saves is a short stable value
(``paper_sampling``, as core's samplers and schedulers save ``euler_ancestral``), the explanation is the tooltip's,
so rewording it breaks no saved graph. The labels earlier versions saved (``"paper sampling (4 views)"``) still
load: they are the ``legacy`` map, which the node resolves to its value.

The host checks a COMBO value against its list, except for an input its ``VALIDATE_INPUTS`` takes (both hosts,
March 2024 and v0.3.x): a node with such an input names it there and returns :meth:`Choices.validate`, and its
function takes :meth:`Choices.resolve`. Only COMBO inputs go there: the host skips min/max checks too for an input
``VALIDATE_INPUTS`` takes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ._checks import NodeInputError

#: The INPUT_TYPES option of a COMBO that lists the labels earlier versions saved (label -> value): the headless
#: workflow checks read it, from the node classes and from a server's ``/object_info`` alike (the frontend
#: ignores options it does not know). ``headless/workflows/conversion.py`` has the same name.
LEGACY_OPTION = "gtex_legacy_values"


@dataclass(frozen=True)
class Choices:
    """The values of one COMBO input (in widget order; the first is the default unless :meth:`input` names
    another), the earlier labels that mean one of them, and a short explanation of each value for the tooltip."""

    values: tuple[str, ...]
    legacy: dict[str, str] = field(default_factory=dict)
    help: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.values or len(set(self.values)) != len(self.values):
            raise ValueError(f"Choices need distinct values, got {self.values}")
        wrong = {k: v for k, v in self.legacy.items() if v not in self.values or k in self.values}
        if wrong:
            raise ValueError(f"legacy labels must map to a value and differ from every value: {wrong}")
        if set(self.help) - set(self.values):
            raise ValueError(f"help for unknown values: {sorted(set(self.help) - set(self.values))}")

    def input(self, default: str | None = None, tooltip_intro: str = "") -> tuple[list[str], dict]:
        """The INPUT_TYPES entry: the values, the default (first value unless given), the tooltip (the intro, then
        ``value: explanation`` for each) and the legacy labels (:data:`LEGACY_OPTION`)."""
        default = self.values[0] if default is None else default
        if default not in self.values:
            raise ValueError(f"default {default!r} is not one of {self.values}")
        explained = "; ".join(f"{v}: {self.help[v]}" for v in self.values if v in self.help)
        tooltip = " ".join(part for part in (tooltip_intro.strip(), explained + "." if explained else "") if part)
        options: dict = {"default": default, "tooltip": tooltip}
        if self.legacy:
            options[LEGACY_OPTION] = dict(self.legacy)
        return (list(self.values), options)

    def accepts(self, given) -> bool:
        return isinstance(given, str) and (given in self.values or given in self.legacy)

    def resolve(self, given, node: str, input_name: str) -> str:
        """The stable value ``given`` means (itself, or the value of a legacy label); NodeInputError naming the
        node, the input, the value given and the values allowed otherwise."""
        if isinstance(given, str):
            if given in self.values:
                return given
            if given in self.legacy:
                return self.legacy[given]
        raise NodeInputError(f"{node}: {self._refusal(given, input_name)}")

    def validate(self, given, input_name: str = "the value") -> bool | str:
        """For ``VALIDATE_INPUTS``: True for a value or a legacy label, and for None (a linked input, whose value
        the host knows only when it runs: :meth:`resolve` checks it then); else the message the node shows."""
        if given is None or self.accepts(given):
            return True
        return self._refusal(given, input_name)

    def _refusal(self, given, input_name: str) -> str:
        return f"{input_name} must be one of {', '.join(self.values)}; got {given!r}"
