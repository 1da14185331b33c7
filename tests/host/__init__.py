"""Host tests: real ComfyUI graphs, headless, on tiny random-weight models.

See ``harness.py`` (the package's engine in one namespace, plus the txt2img prompt), ``probe_nodes.py`` (test-only
nodes that record or interrupt model calls) and ``conftest.py`` (the ``host`` and ``plugin_host`` fixtures). The
tiny models themselves are ``comfyui_genesistex.headless.tiny_models`` (the demo uses them too); full-size
random-weight files in the real on-disk formats are ``comfyui_genesistex.headless.testing.real_format_models``
(the benchmarks use them too).
"""
