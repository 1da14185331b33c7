"""Input specs that several nodes share, so a tooltip or a range is written once.

Each value is an ``INPUT_TYPES`` entry ``(type, options)``; :func:`described` gives a copy with a node's own
tooltip.
"""

from __future__ import annotations

#: Tooltip of the ``control_uncond`` input of every node that takes a depth ControlNet.
CONTROL_UNCOND_TOOLTIP = (
    "On: the depth hints control both the positive and the negative prompt (the ControlNet authors' default and "
    "core Apply ControlNet's; the host runs both as one batched model call per step). Off: the positive prompt "
    "only (the paper's literal wording); the host then makes two model calls per step.")

MODEL = ("MODEL", {"tooltip": "SD1.x / SD2.x / SDXL model (LoRAs and other patches apply)."})
POSITIVE = ("CONDITIONING", {"tooltip": "Prompt conditioning."})
NEGATIVE = ("CONDITIONING", {"tooltip": "Negative prompt conditioning."})
VAE = ("VAE", {"tooltip": "VAE for encoding renderings and decoding results."})
MESH = ("GTEX_MESH", {"tooltip": "The mesh the texture belongs to."})
TEXTURE = ("IMAGE", {"tooltip": "Texture (1, T, T, 3) in the mesh's UVs; never modified in place."})
CAMERAS = ("GTEX_CAMERAS", {"tooltip": "Cameras from GTexCameraSet."})
SEED = ("INT", {"default": 0, "min": 0, "max": 0xFFFFFFFFFFFFFFFF, "tooltip": "Seed."})
STEPS = ("INT", {"default": 20, "min": 1, "max": 1000, "tooltip": "DDIM steps (paper: 20)."})
CFG = ("FLOAT", {"default": 7.5, "min": 0.0, "max": 100.0, "step": 0.1, "round": 0.01,
                 "tooltip": "Classifier-free guidance scale (paper: 7.5)."})
CONTROL_STRENGTH = ("FLOAT", {"default": 1.0, "min": 0.0, "max": 10.0, "step": 0.01,
                              "tooltip": "Depth ControlNet strength."})
CONTROL_UNCOND = ("BOOLEAN", {"default": True, "tooltip": CONTROL_UNCOND_TOOLTIP})
CONTROL_NET = ("CONTROL_NET", {"tooltip": "Depth ControlNet (hints rendered from the mesh)."})


def described(spec: tuple, tooltip: str) -> tuple:
    """A copy of ``spec`` with the node's own ``tooltip`` (the shared spec is never changed)."""
    kind, options = spec
    return (kind, {**options, "tooltip": tooltip})
