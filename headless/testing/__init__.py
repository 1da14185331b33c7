"""Test and benchmark facilities, for the tests and the benchmarks (nothing in the CLI or the nodes uses them):

- ``real_format_models``: full-size random-weight model files in the formats users download (checkpoint,
  depth ControlNet, LoRA; SD1.5 and SDXL), and the full-size SD1.5 UNet in memory; also a script.
- ``comfy_servers``: a real ComfyUI server on loopback (the installation's main.py, this plugin installed).
- ``scene_files``: test scenes (a CesiumMilkTruck-like GLB, a multi-object OBJ).

Modules are imported by name (``from comfyui_genesistex.headless.testing import scene_files``): this file imports
none of them, so ``python -m comfyui_genesistex.headless.testing.real_format_models`` runs it once.
"""

__all__ = ["comfy_servers", "real_format_models", "scene_files"]
