"""GTexViewPrompts: a prompt per camera, from a base prompt and a phrase per direction."""

from __future__ import annotations

from ..gtex_core.diffusion import view_prompts as gvp
from ._checks import finite_numbers
from ._conditioning import VIEW_PROMPTS_KEY, EncodedViewPrompts


def _phrase_input(direction: str):
    return ("STRING", {"default": gvp.DEFAULT_PHRASES[direction],
                       "tooltip": f"Appended to the prompt for cameras that look at the {direction} "
                                  "(empty: the base prompt alone)."})


class GTexViewPrompts:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "clip": ("CLIP", {"tooltip": "The checkpoint's text encoder."}),
                "cameras": ("GTEX_CAMERAS", {"tooltip": "The sampling cameras: the output has one prompt per "
                                                        "camera, in this order."}),
                "text": ("STRING", {"multiline": True, "dynamicPrompts": True,
                                    "tooltip": "What every view shows (the object and its style)."}),
                **{d: _phrase_input(d) for d in gvp.DIRECTIONS},
                "top_elevation": ("FLOAT", {"default": 75.0, "min": 1.0, "max": 90.0, "step": 1.0,
                                            "tooltip": "Cameras at or above this elevation look at the top (at "
                                                       "or below minus it: the bottom)."}),
                "front_half_angle": ("FLOAT", {"default": 45.0, "min": 0.0, "max": 90.0, "step": 1.0,
                                               "tooltip": "Azimuths within this many degrees of 0 are the "
                                                          "front, of 180 the back; the rest are sides."}),
            }
        }

    RETURN_TYPES = ("CONDITIONING", "STRING")
    RETURN_NAMES = ("conditioning", "prompts")
    OUTPUT_TOOLTIPS = ("One prompt per camera (a batch of N) for the texture-space sampler. The refinement nodes "
                       "take it too and give each of their cameras the prompt of its direction.",
                       "Each camera's direction and prompt, a line each.")
    FUNCTION = "encode"
    CATEGORY = "GenesisTex/conditioning"
    DESCRIPTION = ("View-aware prompts against multi-face (Janus) textures: each camera gets the base prompt and "
                   "the phrase of the side it looks at (front / side / back / top / bottom, from its azimuth and "
                   "elevation), so the back view is not asked for a face.")

    def encode(self, clip, cameras, text, front, side, back, top, bottom, top_elevation, front_half_angle):
        finite_numbers("GTexViewPrompts", top_elevation=top_elevation, front_half_angle=front_half_angle)
        phrases = {"front": front, "side": side, "back": back, "top": top, "bottom": bottom}
        prompts = gvp.ViewPrompts(text, phrases, gvp.DirectionRule(float(top_elevation), float(front_half_angle)))
        directions = prompts.directions(cameras)
        cond, pooled = {}, {}
        encoded: dict[str, tuple] = {}
        # Every direction, not only those of these cameras: the refiners paint other camera sets (top views).
        for d in gvp.DIRECTIONS:
            text_d = prompts.text(d)
            if text_d not in encoded:  # directions with the same text are encoded once
                encoded[text_d] = clip.encode_from_tokens(clip.tokenize(text_d), return_pooled=True)
            cond[d], pooled[d] = encoded[text_d]
        table = EncodedViewPrompts(prompts, cond, pooled)
        batch, batch_pooled = table.batch(cameras)
        opts = {VIEW_PROMPTS_KEY: table}
        if batch_pooled is not None:
            opts["pooled_output"] = batch_pooled
        listing = "\n".join(f"view {i} ({c.elevation:g}, {c.azimuth:g}) {d}: {prompts.text(d)}"
                            for i, (c, d) in enumerate(zip(cameras, directions)))
        return ([[batch, opts]], listing)
