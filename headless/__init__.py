"""Headless execution of GenesisTex graphs in a ComfyUI engine in this process (the CLI, the tests, the benchmarks).

- ``locate``: where the ComfyUI installation and this package's folders are; the installation's version.
- ``host_options``: ``HostOptions``, ComfyUI's own device and precision options for the engine.
- ``host``: ``start_host`` and the one ``Host`` per process: ComfyUI loaded, its nodes and custom node packages.
- ``execution``: validating and executing API-format prompts in the host; ``PromptResult``.
- ``server_stub``: ``StubServer``, ComfyUI's prompt server as the executors see it, recording their messages.
- ``logs``: collecting ComfyUI's log records and holding back the executor's node-exception records.
- ``errors``: every headless error class, all ``GTexError`` subclasses.
- ``workflow``: UI-format <-> API-format workflows and their checks against node definitions.
- ``overrides``: the ``run``/``batch`` overrides, LoRA insertion and tiny-model loader swaps on API prompts.
- ``api_prompt``: building API-format prompts from node definitions, in code.
- ``builder``: building laid-out UI-format workflows in code; ``shipped_workflows``: the shipped ones.
- ``runs``: one CLI run: load, override, check, validate and execute a workflow; the files it wrote.
- ``staging``: copying a mesh given on the command line into the input folder.
- ``progress``: ``ProgressPrinter``, the CLI's progress line.
- ``batch``: resumable runs over many meshes / (mesh, prompt) items.
- ``demo``: the shipped pipeline on the bundled mesh with tiny models, and turntable pictures.
- ``report``: quality reports over (mesh, prompt) items.
- ``tiny_models``: a custom node package of tiny random-weight SD models for the demo and the tests.

Nothing here is imported by the plugin itself (``__init__.py`` / ``nodes``).
"""
