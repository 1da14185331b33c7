"""The one base error of GenesisTex.

Every error that GenesisTex raises on purpose (bad input, a precondition not met, a run that failed) derives from
:class:`GTexError`, so a caller (the CLI, a script, a test) catches one type. It derives from ``ValueError`` because
nearly all of them are "this value is not usable"; errors of the headless layer (no ComfyUI found, a prompt that
failed) derive from it too. Messages name what was wrong and how to fix it in core terms (``uv.unwrap``); the node
layer adds the UI node to use (``GTexUVUnwrap``).
"""

from __future__ import annotations


class GTexError(ValueError):
    """Base of every error GenesisTex raises on purpose."""

