"""Headless execution of GenesisTex graphs in a ComfyUI engine (CLI and tests).

- ``engine``: one ComfyUI engine in this process (``start_host``), running API-format prompts.
- ``workflow``: UI-format <-> API-format workflows, checks against node definitions, overrides, loader swaps.
- ``tiny_models``: a custom node package of tiny random-weight SD models for the demo and the tests.

Nothing here is imported by the plugin itself (``__init__.py`` / ``nodes``).
"""
