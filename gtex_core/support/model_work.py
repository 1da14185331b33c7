"""The model's work, counted the same way on every device: latent pixels x batch, summed over the model's calls.

A diffusion model's time and memory grow with what it is shown: a (B, C, h, w) latent costs about B * h * w of
work per call, whatever the card. Counting that (instead of seconds) states the refinement's cost in a figure that
is the same on a CPU and on a GPU: the nodes count the calls the host actually makes (their info outputs), the
evaluation's oracle pipeline counts what the same settings would ask of a model, and the benchmarks print both.

The unit of the tables is the *view-evaluation*: one model call on one 512² view's latent (64 x 64 = 4096 latent
pixels); a paper inpainting canvas (512 x 1024) with CFG is 4 of them per step.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Latent pixels of one 512² SD view: the unit the tables divide by.
VIEW_LATENT_PIXELS = 64 * 64


@dataclass
class ModelWork:
    """Calls of the diffusion model and the latent pixels they were given (batch x height x width, summed)."""

    calls: int = 0
    latent_pixels: int = 0

    def add(self, batch: int, height: int, width: int, calls: int = 1) -> None:
        """Count ``calls`` model calls on a (batch, C, height, width) latent."""
        if min(batch, height, width, calls) < 0:
            raise ValueError(f"model work cannot be negative: batch {batch}, {height}x{width}, {calls} calls")
        self.calls += int(calls)
        self.latent_pixels += int(calls) * int(batch) * int(height) * int(width)

    def __add__(self, other: ModelWork) -> ModelWork:
        return ModelWork(self.calls + other.calls, self.latent_pixels + other.latent_pixels)

    @property
    def view_evaluations(self) -> float:
        """The work in 512²-view evaluations (:data:`VIEW_LATENT_PIXELS`)."""
        return self.latent_pixels / VIEW_LATENT_PIXELS

    def describe(self) -> str:
        """One line for a node's info output."""
        return (f"model work: {self.calls} model calls, {self.latent_pixels:,} latent pixels "
                f"(= {self.view_evaluations:.1f} evaluations of a 512² view)")


def guidance_batch(cfg: float) -> int:
    """Latents per image in one model call: 2 with classifier-free guidance (the host batches cond and uncond),
    1 at CFG 1 (the host skips the unconditional pass)."""
    return 1 if float(cfg) == 1.0 else 2


def diffusion_work(images: int, height: int, width: int, steps: int, cfg: float, batch: int = 1) -> ModelWork:
    """What a sampler asks of the model for ``images`` pixel images of ``width`` x ``height`` (latents at 1/8),
    ``steps`` model steps each, ``batch`` images per call (the texture-space sampler: all views in one call)."""
    if batch < 1:
        raise ValueError(f"batch must be at least 1, got {batch}")
    work = ModelWork()
    full, rest = divmod(int(images), int(batch))
    work.add(guidance_batch(cfg) * batch, height // 8, width // 8, calls=full * int(steps))
    if rest:
        work.add(guidance_batch(cfg) * rest, height // 8, width // 8, calls=int(steps))
    return work
