"""Host tests: real ComfyUI graphs, headless, on tiny random-weight models.

See ``harness.py`` (the engine wrapper), ``tiny_models/`` (test-only loader
nodes) and ``conftest.py`` (the ``host`` and ``plugin_host`` fixtures).
"""
