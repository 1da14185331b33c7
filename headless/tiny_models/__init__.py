"""Tiny random-weight Stable Diffusion models as a ComfyUI custom node package, for the demo and the tests.

Loaded by :mod:`..engine.host` (``Host.load_tiny_models``) and by the browser tests' server as a custom node package
(V1 API), which is why this folder is a package with ``NODE_CLASS_MAPPINGS`` here and only relative imports inside.

- :mod:`.models`: the tiny SD1.5/SDXL UNet, CLIP, VAE and ControlNet, built from the host's own classes.
- :mod:`.nodes`: the node classes (``GTexTestTinyCheckpoint``, ``GTexTestTinyControlNet``, ``GTexTestValue``,
  ``GTexTestSink``) and their mappings.
- :mod:`.preview3d`: a ``Preview3D`` stand-in for hosts older than core's.

Not part of the plugin: ComfyUI loads it only when the harness or the CLI's ``--tiny-models`` ask for it.
"""

from .nodes import NODE_CLASS_MAPPINGS, NODE_DISPLAY_NAME_MAPPINGS

__all__ = ["NODE_CLASS_MAPPINGS", "NODE_DISPLAY_NAME_MAPPINGS"]
