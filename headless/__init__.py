"""Headless execution of GenesisTex graphs in a ComfyUI engine in this process (the CLI, the tests, the benchmarks),
and the client of running ComfyUI servers. One subpackage per concern; each ``__init__`` is its public face.

- ``engine``: the ComfyUI engine in this process: where ComfyUI is, its options, ``start_host`` and the ``Host``,
  executing prompts, the stub prompt server, log capture.
- ``workflows``: workflows as data: UI <-> API conversion and checks, workflow files (shipped or named by path),
  run overrides and loader swaps, building prompts and UI workflows in code, the shipped workflows.
- ``runs``: runs in this process: one run, staging meshes, progress displays, resumable batches, the demo and the
  quality report's model runs.
- ``remote``: ``batch --server``: the items of a batch on running ComfyUI servers over their HTTP API and ``/ws``.
- ``testing``: test and benchmark facilities: real-format random-weight model files, a ComfyUI server on
  loopback, test scenes.
- ``tiny_models``: a custom node package of tiny random-weight SD models for the demo and the tests.
- ``errors``: every headless error class, all ``GTexError`` subclasses (shared by all of the above).

The layers: ``engine`` and ``workflows`` import neither each other nor the rest; ``runs`` uses both; ``remote``
uses ``workflows`` and the batch rules of ``runs`` (it never starts the engine). Nothing here is imported by the plugin
itself (``__init__.py`` / ``nodes``), and importing it imports no ComfyUI code.
"""
