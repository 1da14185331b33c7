"""GenesisTex for ComfyUI: text-to-texture by texture-space sampling (CVPR 2024), as custom nodes.

ComfyUI imports this package from custom_nodes/ and reads NODE_CLASS_MAPPINGS. Importing has no side effects.
"""

from .nodes import NODE_CLASS_MAPPINGS, NODE_DISPLAY_NAME_MAPPINGS

__version__ = "0.1.0"
__all__ = ["NODE_CLASS_MAPPINGS", "NODE_DISPLAY_NAME_MAPPINGS"]
