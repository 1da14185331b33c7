"""Every sampling type of the host: the schedule comes from the model_sampling the host samples with.

``GTexTestRecordCalls`` (``probe_nodes.py``) records what the UNet receives on every call: the sigmas, the batch
size, which chunks (cond/uncond) it holds and whether ControlNet output came with it.
"""

from __future__ import annotations

import math
import types

import host_features
import pytest
import torch

from .probe_nodes import GTexTestRecordCalls
from .test_refine_graph import refine_prompt
from .test_sampler_graph import sampler_prompt


@pytest.fixture(scope="module")
def recorder(plugin_host):
    return GTexTestRecordCalls.RECORDS


def _patched(p, node_id, model_src, class_type, inputs):
    p[node_id] = {"class_type": class_type, "inputs": {"model": model_src, **inputs}}
    return [node_id, 0]


SAMPLING_PATCHES = {
    "lcm": ("ModelSamplingDiscrete", {"sampling": "lcm", "zsnr": False}),
    "v_zsnr": ("ModelSamplingDiscrete", {"sampling": "v_prediction", "zsnr": True}),
    "edm_v": ("ModelSamplingContinuousEDM", {"sampling": "v_prediction", "sigma_max": 120.0, "sigma_min": 0.002}),
}


def _host_schedule(plugin_host, kind):
    """The patched model_sampling the core node makes, built directly (for the expected grid)."""
    cls = plugin_host.node_class_mappings[SAMPLING_PATCHES[kind][0]]
    tiny = plugin_host.node_class_mappings["GTexTestTinyCheckpoint"]
    model = tiny().load(0, "sd15")[0]
    (patched,) = getattr(cls(), cls.FUNCTION)(model, **SAMPLING_PATCHES[kind][1])
    from comfyui_genesistex.nodes import _schedules

    return _schedules.model_sampling_of(patched)


def _sampler_with(host, kind, steps, recorder_key="calls"):
    p = sampler_prompt(host, steps=steps, control=False)
    cls, inputs = SAMPLING_PATCHES[kind]
    src = _patched(p, "ms", ["ckpt", 0], cls, inputs)
    p["rec"] = {"class_type": "GTexTestRecordCalls", "inputs": {"model": src, "key": recorder_key}}
    p["gtex"]["inputs"]["model"] = ["rec", 0]
    return p


def _sigmas(records):
    return torch.stack([r["sigma"][0] for r in records]).double()


def _on_grid(sigmas, grid):
    d = (sigmas[:, None].log() - grid.double()[None].log()).abs().min(dim=1).values
    return bool((d < 1e-4).all())


@pytest.mark.parametrize("kind", ["lcm", "v_zsnr"])
def test_sampler_runs_the_patched_discrete_schedule(plugin_host, inputs, recorder, kind):
    steps = 4
    ms = _host_schedule(plugin_host, kind)
    grid = ms.sigmas.detach().cpu()
    assert len(grid) == (50 if kind == "lcm" else 1000)  # the measured failure: lcm ran the 1000-step eps grid
    r = plugin_host.run_prompt(_sampler_with(plugin_host, kind, steps))
    sig = _sigmas(recorder["calls"])
    assert len(recorder["calls"]) == steps  # cfg 5, no control: cond and uncond batched, one call per step
    assert math.isclose(float(sig[0]), float(grid[-1]), rel_tol=1e-4)  # starts at the patched sigma_max
    assert bool((sig[1:] < sig[:-1]).all()) and _on_grid(sig, grid)
    assert torch.isfinite(r.output("gtex", 0)).all()


def test_zero_terminal_snr_starts_from_pure_noise(plugin_host, inputs, recorder):
    plugin_host.run_prompt(_sampler_with(plugin_host, "v_zsnr", 3))
    assert float(_sigmas(recorder["calls"])[0]) > 4000  # 4518.8: alpha_T ~ 0, not 14.6


def test_continuous_edm_schedule(plugin_host, inputs, recorder):
    r = plugin_host.run_prompt(_sampler_with(plugin_host, "edm_v", 5))
    sig = _sigmas(recorder["calls"])
    assert math.isclose(float(sig[0]), 120.0, rel_tol=1e-4)
    assert bool((sig[1:] < sig[:-1]).all()) and float(sig[-1]) >= 0.002
    # log-linear in time: equal ratios between steps
    ratios = (sig[1:] / sig[:-1]).log()
    assert torch.allclose(ratios, ratios[0].expand_as(ratios), rtol=1e-3)
    assert torch.isfinite(r.output("gtex", 0)).all()


def test_refinement_uses_the_patched_schedule(plugin_host, inputs, recorder):
    p = refine_prompt(plugin_host)
    cls, inp = SAMPLING_PATCHES["lcm"]
    src = _patched(p, "ms", ["ckpt", 0], cls, inp)
    p["rec"] = {"class_type": "GTexTestRecordCalls", "inputs": {"model": src, "key": "refine"}}
    for node in ("inpaint", "img2img"):
        p[node]["inputs"]["model"] = ["rec", 0]
    r = plugin_host.run_prompt(p)
    grid = _host_schedule(plugin_host, "lcm").sigmas
    calls = recorder["refine"]
    assert calls and _on_grid(_sigmas(calls), grid)
    assert torch.isfinite(r.output("img2img", 0)).all()


# ---------------------------------------------------------------------------- the schedule from stubs


def _stub_model(ms):
    return types.SimpleNamespace(get_model_object=lambda name: ms, model=types.SimpleNamespace(model_config=None))


def _core_kinds(plugin_host) -> dict:
    """A model_sampling object of every kind the host's classes and core nodes make."""
    import comfy.model_sampling as cms

    combos = {"eps": (cms.ModelSamplingDiscrete, cms.EPS), "v": (cms.ModelSamplingDiscrete, cms.V_PREDICTION),
              "edm_cont": (cms.ModelSamplingContinuousEDM, getattr(cms, "EDM", cms.V_PREDICTION)),
              "v_cont": (getattr(cms, "ModelSamplingContinuousV", cms.ModelSamplingContinuousEDM), cms.V_PREDICTION)}
    if hasattr(cms, "X0"):
        combos["x0"] = (cms.ModelSamplingDiscrete, cms.X0)
    out = {name: type("MS", bases, {})(None) for name, bases in combos.items()}
    out.update({kind: _host_schedule(plugin_host, kind) for kind in SAMPLING_PATCHES})  # lcm, zsnr, EDM node
    return out


@pytest.mark.parametrize("steps", [1, 4, 8, 20])
def test_schedule_of_every_core_kind(plugin_host, steps):
    from comfyui_genesistex.nodes import _schedules

    for name, ms in _core_kinds(plugin_host).items():
        sched = _schedules.noise_schedule(_stub_model(ms), "test")
        sig = sched.linear_time(steps)
        assert sig.shape == (steps + 1,) and bool(torch.isfinite(sig).all()), name
        assert float(sig[-1]) == 0.0 and bool((sig[1:] < sig[:-1]).all()), name
        assert math.isclose(float(sig[0]), float(ms.sigma_max), rel_tol=1e-5), name
        if sched.grid is not None:
            assert _on_grid(sig[:-1], ms.sigmas), name
            # integer timesteps: the host maps each sigma back to a whole timestep
            t = ms.timestep(sig[:-1].float())
            assert torch.allclose(t.float(), t.float().round()), name


def test_flow_models_get_the_flow_schedule_and_other_forms_are_refused(plugin_host):
    import comfy.model_sampling as cms

    from comfyui_genesistex.nodes import _schedules

    const = getattr(cms, "CONST", None)
    flow = getattr(cms, "ModelSamplingDiscreteFlow", None)
    if const is None or flow is None:
        host_features.feature_missing(plugin_host.version, "flow-matching sampling classes")
    ms = type("MS", (flow, const), {})(None)
    ms.set_parameters(shift=3.0)
    sched = _schedules.noise_schedule(_stub_model(ms), "GTexTextureSpaceSampler")
    sig = sched.linear_time(4)
    assert sched.flow and float(sig[0]) == pytest.approx(1.0) and float(sig[-1]) == 0.0
    assert [float(x) for x in sig[:-1]] == pytest.approx([3 * t / (1 + 2 * t) for t in (1, 0.75, 0.5, 0.25)],
                                                         abs=1e-3)
    rflow = getattr(cms, "COSMOS_RFLOW", None)
    if rflow is None:
        return
    other = type("MS", (cms.ModelSamplingContinuousEDM, rflow), {})(None)
    with pytest.raises(_schedules.ModelCompatibilityError, match="COSMOS_RFLOW") as err:
        _schedules.noise_schedule(_stub_model(other), "GTexTextureSpaceSampler")
    # a GTexError: the CLI and the executor's report give its message in one line, no traceback
    from comfyui_genesistex.gtex_core.errors import GTexError
    from comfyui_genesistex.headless.engine import execution

    assert isinstance(err.value, GTexError) and isinstance(err.value, TypeError)
    assert execution.is_gtex_error(f"{type(err.value).__module__}.{type(err.value).__name__}")


def test_too_many_steps_for_the_grid(plugin_host, inputs):
    p = _sampler_with(plugin_host, "lcm", 60)
    r = plugin_host.run_prompt(p, check=False)
    assert "has 50 timesteps" in r.error_summary()


# ---------------------------------------------------------------------------- control on both sides


@pytest.mark.parametrize("control_uncond", [True, False])
def test_control_sides_and_batching(plugin_host, inputs, recorder, control_uncond):
    steps, n = 2, 4
    p = sampler_prompt(plugin_host, steps=steps, control_uncond=control_uncond)
    p["rec"] = {"class_type": "GTexTestRecordCalls", "inputs": {"model": ["ckpt", 0], "key": "sides"}}
    p["gtex"]["inputs"]["model"] = ["rec", 0]
    plugin_host.run_prompt(p)
    calls = recorder["sides"]
    if control_uncond:  # one batched 2N call per step, both halves controlled
        assert len(calls) == steps
        assert all(c["batch"] == 2 * n and sorted(c["chunks"]) == [0, 1] and c["control"] for c in calls)
    else:  # positive-only control: the host cannot batch, two N calls per step, only cond controlled
        assert len(calls) == 2 * steps
        assert all(c["batch"] == n and len(c["chunks"]) == 1 for c in calls)
        assert {(c["chunks"][0], c["control"]) for c in calls} == {(0, True), (1, False)}


def test_control_uncond_default_is_both_sides(plugin_host):
    for node in ("GTexTextureSpaceSampler", "GTexRefInpaint", "GTexImg2ImgRefine"):
        spec = plugin_host.node_class_mappings[node].INPUT_TYPES()["required"]["control_uncond"]
        assert spec[1]["default"] is True
        assert "guess" not in spec[1]["tooltip"].lower()
