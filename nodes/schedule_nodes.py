"""GTexDynamicAlignSchedule."""

from __future__ import annotations

from ..gtex_core.diffusion import align as galign
from ..gtex_core.render import cameras as gcam
from ._checks import finite_numbers
from ._choices import Choices

NODE = "GTexDynamicAlignSchedule"
#: shape value -> the core's schedule kind (gtex_core.diffusion.align.AlignSchedule)
_KINDS = {"paper": "paper", "constant": "constant", "per_step": "list"}
SHAPES = Choices(
    values=tuple(_KINDS),
    legacy={"paper (weak, strong mid-term, weak)": "paper", "per-step list": "per_step"},
    help={"paper": "the paper's shape, weak early, strong mid-term, weak late (low, high, rise_end, fall_start)",
          "constant": "high at every step",
          "per_step": "the values list, first to last step"},
)


class GTexDynamicAlignSchedule:
    @classmethod
    def INPUT_TYPES(cls):
        return {
            "required": {
                "shape": SHAPES.input("paper", "How strongly the per-view latent textures are pulled to their "
                                               "merge over the steps (paper Sec. 3.3.1)."),
                "low": ("FLOAT", {"default": 0.1, "min": 0.0, "max": 1.0, "step": 0.01,
                                  "tooltip": "paper shape: c at the first and last steps."}),
                "high": ("FLOAT", {"default": 0.9, "min": 0.0, "max": 1.0, "step": 0.01,
                                   "tooltip": "paper shape: c in the middle; constant: c at every step."}),
                "rise_end": ("FLOAT", {"default": 0.3, "min": 0.0, "max": 1.0, "step": 0.01,
                                       "tooltip": "paper shape: progress (0 = first step, 1 = last) where c "
                                                  "reaches high."}),
                "fall_start": ("FLOAT", {"default": 0.7, "min": 0.0, "max": 1.0, "step": 0.01,
                                         "tooltip": "paper shape: progress where c starts falling back to low."}),
                "values": ("STRING", {"default": "0.1, 0.5, 0.9, 0.9, 0.5, 0.1",
                                      "tooltip": "per_step shape: c values from first to last step "
                                                 "(resampled to the step count)."}),
                "preview_steps": ("INT", {"default": 20, "min": 1, "max": 1000,
                                          "tooltip": "Step count of the preview plot only."}),
            }
        }

    RETURN_TYPES = ("GTEX_ALIGN_SCHEDULE", "IMAGE")
    RETURN_NAMES = ("schedule", "plot")
    OUTPUT_TOOLTIPS = ("The c(t) schedule for GTexTextureSpaceSampler.", "c over the steps.")
    FUNCTION = "build"
    CATEGORY = "GenesisTex/sampling"
    DESCRIPTION = "Dynamic-alignment strength c(t) over the denoising steps."

    @classmethod
    def VALIDATE_INPUTS(cls, shape):
        return SHAPES.validate(shape, "shape")  # labels of earlier versions load too

    def build(self, shape, low, high, rise_end, fall_start, values, preview_steps):
        finite_numbers(NODE, low=low, high=high, rise_end=rise_end, fall_start=fall_start)
        kind = _KINDS[SHAPES.resolve(shape, NODE, "shape")]
        vals = tuple(gcam.parse_angle_list(values, "values")) if kind == "list" else ()
        sched = galign.AlignSchedule(kind, float(low), float(high), float(rise_end), float(fall_start), vals)
        plot = galign.plot_schedule(sched.weights(int(preview_steps)))  # also validates
        return (sched, plot[None])
