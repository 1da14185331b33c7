"""The noise schedule the host will sample a MODEL with, read from its ``model_sampling`` object (patches
included); noise forms texture-space sampling cannot follow are refused by name. Imported only at run time."""

from __future__ import annotations

from ._model_checks import ModelCompatibilityError, is_flow_model, model_kind, model_sampling_of


def _sampling_type_name(ms) -> str:
    bases = [b.__name__ for b in type(ms).__mro__[1:] if b.__module__.startswith("comfy")]
    return f"{type(ms).__name__} ({', '.join(bases[:3])})" if bases else type(ms).__name__


def noise_schedule(model, node: str):
    """The model's :class:`~gtex_core.diffusion.sampling.NoiseSchedule`, from the sampling object the host will use.

    Supported: noise added as x = x0 + sigma eps (the host's EPS family: eps, v-prediction, EDM, x0, LCM, zero
    terminal SNR) on a discrete grid (ModelSamplingDiscrete and its subclasses) or in continuous time
    (ModelSamplingContinuousEDM / ContinuousV), and flow matching, x = (1 - sigma) x0 + sigma eps (CONST with
    ModelSamplingDiscreteFlow or ModelSamplingFlux: their shifted sigma grids, shift patches included). Other
    noise forms are refused, naming the type.
    """
    import comfy.model_sampling as cms

    from ..gtex_core.diffusion import sampling as gs

    ms = model_sampling_of(model)
    kind = _sampling_type_name(ms)
    flows = tuple(c for c in (getattr(cms, "ModelSamplingDiscreteFlow", None), getattr(cms, "ModelSamplingFlux", None))
                  if c is not None)
    if is_flow_model(model) and isinstance(ms, flows):
        grid = ms.sigmas.detach().float().cpu()
        return gs.NoiseSchedule(kind, grid, float(grid[0]), float(grid[-1]), flow=True)
    refused = tuple(c for c in (getattr(cms, "CONST", None), getattr(cms, "COSMOS_RFLOW", None),
                                getattr(cms, "StableCascadeSampling", None)) if c is not None)
    if isinstance(ms, refused) or not isinstance(ms, cms.EPS):
        raise ModelCompatibilityError(
            f"{node} samples models whose noise is added as x0 + sigma * noise (eps, v-prediction, EDM, LCM) or "
            f"flow-matching models on a discrete or FLUX sigma grid; the MODEL {model_kind(model)} samples with "
            f"{kind}. Remove the ModelSampling node in front of it or use an SD1.x/SD2.x/SDXL, FLUX or SD3 model."
        )
    continuous = tuple(c for c in (getattr(cms, "ModelSamplingContinuousEDM", None),) if c is not None)
    if isinstance(ms, continuous):
        return gs.NoiseSchedule(kind, None, float(ms.sigma_min), float(ms.sigma_max))
    if isinstance(ms, cms.ModelSamplingDiscrete):
        grid = ms.sigmas.detach().float().cpu()
        return gs.NoiseSchedule(kind, grid, float(grid[0]), float(grid[-1]))
    raise ModelCompatibilityError(
        f"{node}: the MODEL {model_kind(model)} samples with {kind}, which is neither a discrete-timestep nor a "
        "continuous EDM schedule; use an SD1.x/SD2.x/SDXL model or remove the ModelSampling node in front of it."
    )
