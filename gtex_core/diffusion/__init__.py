"""Algorithm 1 and the paper's diffusion-side math: schedules, alignment, cross-view consistency, prompts.

The diffusion side of the paper over any denoiser: Algorithm 1 in k-diffusion form with its noise schedules
(``sampling``), dynamic alignment and c(t) (``align``), cross-view attention and group-norm math (``consistency``),
per-view prompts (``view_prompts``) and prompt-token prefixes (``prefix_tokens``).
"""

from . import align, consistency, prefix_tokens, sampling, view_prompts

__all__ = [
    "align", "consistency", "prefix_tokens", "sampling", "view_prompts",
]
