"""GTexTextureSpaceSampler in the real engine with the tiny models."""

from __future__ import annotations

import pytest
import torch

from comfyui_genesistex.headless.workflows import PromptBuilder

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host


def sampler_prompt(host, seed=1, steps=3, cfg=5.0, arch="sd15", control=True, control_arch=None, size=128,
                   mesh_file="3d/fuze.obj", control_uncond=False, views="0, 90, 180, 270"):
    """The sampler graph with the tiny models; widgets not named here keep their node defaults."""
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    ckpt = g.add("ckpt", "GTexTestTinyCheckpoint", seed=0, arch=arch)
    pos = g.add("pos", "CLIPTextEncode", text="a painted can", clip=ckpt[1])
    neg = g.add("neg", "CLIPTextEncode", text="blurry", clip=ckpt[1])
    mesh = g.add("mesh", "GTexLoadMesh", mesh_file=mesh_file)
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, texture_size=256, padding=2)
    cams = g.add("cams", "GTexCameraSet", preset="custom", elevations="0", azimuths=views,
                 width=size, height=size)
    sched = g.add("sched", "GTexDynamicAlignSchedule")
    gtex = g.add("gtex", "GTexTextureSpaceSampler", model=ckpt[0], positive=pos, negative=neg, vae=ckpt[2],
                 mesh=uv, cameras=cams, schedule=sched, seed=seed, steps=steps, cfg=cfg,
                 control_uncond=control_uncond, texture_size=128)
    g.add("sink", "GTexTestSink", value=gtex)
    if control:
        cnet = g.add("cnet", "GTexTestTinyControlNet", seed=0, arch=control_arch or arch)
        g.set(gtex, control_net=cnet)
    return g.prompt()


def test_sampler_graph_runs(plugin_host, inputs):
    r = plugin_host.run_prompt(sampler_prompt(plugin_host))
    texture, coverage, views, hints = (r.output("gtex", k) for k in range(4))
    assert texture.shape == (1, 128, 128, 3) and coverage.shape == (1, 128, 128)
    assert views.shape == (4, 128, 128, 3) and hints.shape == (4, 128, 128, 3)
    assert torch.isfinite(texture).all() and float(texture.min()) >= 0 and float(texture.max()) <= 1
    assert 0.05 < float(coverage.mean()) < 1.0  # fuze's charts fill about a third of its atlas
    # texels no view saw are filled from the painted surface nearby: none left black, gutters included
    unseen = coverage[0] < 0.5
    assert bool(unseen.any()) and float(texture[0][unseen].amax(-1).min()) > 0.0
    # progress: one update per step
    assert any(total == 3 for _, total in r.progress)
    plot = r.output("sched", 1)
    assert plot.shape[0] == 1 and plot.shape[-1] == 3


def test_seed_determinism(plugin_host, inputs):
    a = plugin_host.run_prompt(sampler_prompt(plugin_host, seed=5)).output("gtex", 0)
    b = plugin_host.run_prompt(sampler_prompt(plugin_host, seed=5)).output("gtex", 0)
    c = plugin_host.run_prompt(sampler_prompt(plugin_host, seed=6)).output("gtex", 0)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def _recorded(host, key, **kw):
    """The sampler prompt with the UNet calls recorded (GTexTestRecordCalls) under ``key``."""
    p = sampler_prompt(host, **kw)
    p["rec"] = {"class_type": "GTexTestRecordCalls", "inputs": {"model": ["ckpt", 0], "key": key}}
    p["gtex"]["inputs"]["model"] = ["rec", 0]
    return p


def test_cfg_one_without_uncond(plugin_host, inputs):
    """At CFG 1 the host drops the negative prompt: every step is one call on the N views' cond chunk only."""
    records = plugin_host.node_class_mappings["GTexTestRecordCalls"].RECORDS
    r = plugin_host.run_prompt(_recorded(plugin_host, "cfg1", cfg=1.0, steps=2))
    assert torch.isfinite(r.output("gtex", 0)).all()
    calls = records["cfg1"]
    assert len(calls) == 2 and all(c["chunks"] == [0] and c["batch"] == 4 for c in calls)
    plugin_host.run_prompt(_recorded(plugin_host, "cfg5", cfg=5.0, steps=2))
    assert any(1 in c["chunks"] for c in records["cfg5"])  # with guidance the uncond chunk is there
    assert all(c["y"] is None for c in records["cfg5"])  # an SD1.5 model gets no ADM vector


def test_sdxl_architecture(plugin_host, inputs):
    """An SDXL-architecture model samples with SDXL conditioning: the ADM vector (pooled text + six size/crop
    embeddings; an SD1.5 model gets none) on every call, for all N views; the views paint the texture."""
    from comfyui_genesistex.headless.tiny_models.models import CLIP_HIDDEN

    records = plugin_host.node_class_mappings["GTexTestRecordCalls"].RECORDS
    r = plugin_host.run_prompt(_recorded(plugin_host, "sdxl", arch="sdxl", steps=2))
    texture, coverage = r.output("gtex", 0), r.output("gtex", 1)
    assert texture.shape == (1, 128, 128, 3) and torch.isfinite(texture).all()
    calls = records["sdxl"]
    assert calls and all(c["y"] == (c["batch"], CLIP_HIDDEN + 6 * 256) for c in calls)
    assert all(c["batch"] % 4 == 0 for c in calls)
    painted = texture[0][coverage[0] > 0.5]
    assert float(painted.std()) > 1e-3 and float(coverage.mean()) > 0.05


def test_sdxl_controlnet_on_sd15_model_refused(plugin_host, inputs):
    r = plugin_host.run_prompt(sampler_prompt(plugin_host, arch="sd15", control_arch="sdxl"), check=False)
    msg = r.error_summary()
    assert "does not match the model" in msg and "SDXL-type" in msg and "SD15" in msg


def test_mesh_outside_views(plugin_host, inputs):
    """A top view through the hole of a ring sees no surface: a clear error before sampling."""
    import trimesh

    trimesh.creation.torus(1.0, 0.2).export(inputs / "ring.obj")
    p = sampler_prompt(plugin_host, mesh_file="3d/ring.obj", views="0")
    p["uv"]["inputs"]["mode"] = "xatlas"
    # along the ring axis (+Z)
    p["cams"]["inputs"].update({"elevations": "0", "projection": "orthographic", "ortho_scale": 0.3})
    r = plugin_host.run_prompt(p, check=False)
    assert "outside every camera view" in r.error_summary()


def test_bad_view_size(plugin_host, inputs):
    p = sampler_prompt(plugin_host)
    p["gtex"]["inputs"]["view_size"] = 100
    r = plugin_host.run_prompt(p, check=False)
    assert "multiple of 8" in r.error_summary()


def recorded_prompt(host, control_uncond, cfg=5.0):
    p = sampler_prompt(host, control_uncond=control_uncond, cfg=cfg, steps=2)
    p["rec"] = {"class_type": "GTexTestRecordControlNet", "inputs": {"control_net": ["cnet", 0], "key": "rec"}}
    p["gtex"]["inputs"]["control_net"] = ["rec", 0]
    p["hints"] = {"class_type": "GTexTestSink", "inputs": {"value": ["gtex", 3]}}
    return p


def check_hints_in_view_order(records, hints, expected_chunks_per_call):
    """Every control-model call saw, for each chunk of N = 4 views, hint n at position n."""
    n = hints.shape[0]
    ref = hints.movedim(-1, 1)
    assert records
    for hint, batch in records:
        assert hint.shape[0] == batch and batch % n == 0
        assert batch // n in expected_chunks_per_call
        for chunk in range(batch // n):
            got = hint[chunk * n:(chunk + 1) * n]
            assert torch.allclose(got, ref, atol=1e-5), "view n must receive depth hint n"


@pytest.mark.parametrize("control_uncond", [False, True])
def test_each_view_gets_its_own_hint(plugin_host, inputs, control_uncond):
    records = plugin_host.node_class_mappings["GTexTestRecordControlNet"].RECORDS
    r = plugin_host.run_prompt(recorded_prompt(plugin_host, control_uncond))
    hints = r.output("gtex", 3)
    rec = records["rec"]
    # without guess mode only the cond chunk has control (1 chunk per call); with it cond and uncond share
    # the same ControlNet and run batched (2 chunks) when memory allows
    check_hints_in_view_order(rec, hints, {1} if not control_uncond else {2})
    assert len(rec) == 2  # 2 steps, one control call each
    distinct = [float((hints[i] - hints[j]).abs().max()) for i in range(4) for j in range(i)]
    assert min(distinct) > 0.01  # the four views' hints really differ


def test_hints_when_chunks_run_separately(plugin_host, inputs, monkeypatch):
    """Force the host to run cond and uncond as separate chunks (no free memory to batch them)."""
    import comfy.samplers

    # The host batches chunks only while model.memory_required(batch) fits in free memory; make every batch
    # "too big" inside the batching code only (model loading keeps its real estimate).
    calc = "calc_cond_batch" if hasattr(comfy.samplers, "calc_cond_batch") else "calc_cond_uncond_batch"
    real_calc = getattr(comfy.samplers, calc)

    class NoRoom:
        def __init__(self, model):
            self._model = model

        def __getattr__(self, name):
            return getattr(self._model, name)

        def memory_required(self, *args, **kwargs):
            return float("inf")

    monkeypatch.setattr(comfy.samplers, calc, lambda model, *a, **k: real_calc(NoRoom(model), *a, **k))
    records = plugin_host.node_class_mappings["GTexTestRecordControlNet"].RECORDS
    r = plugin_host.run_prompt(recorded_prompt(plugin_host, True))
    rec = records["rec"]
    check_hints_in_view_order(rec, r.output("gtex", 3), {1})
    assert len(rec) == 4  # 2 steps x (cond, uncond) run one chunk at a time


def test_interrupt_mid_run_then_next_run_succeeds(plugin_host, inputs):
    p = sampler_prompt(plugin_host, steps=4)
    p["stop"] = {"class_type": "GTexTestInterruptAfter", "inputs": {"model": ["ckpt", 0], "calls": 2}}
    p["gtex"]["inputs"]["model"] = ["stop", 0]
    r = plugin_host.run_prompt(p, check=False)
    assert not r.success
    assert any(ev == "execution_interrupted" for ev, *_ in r.messages) or "Interrupt" in r.error_summary()
    assert len([1 for v, t in r.progress if t == 4]) < 4  # stopped before the last step
    ok = plugin_host.run_prompt(sampler_prompt(plugin_host, steps=2))
    assert torch.isfinite(ok.output("gtex", 0)).all()


def test_non_unet_model_refused(plugin_host, inputs):
    """A MODEL whose diffusion model is not a UNet (e.g. a DiT) gets a clear error naming it."""
    import types

    class TinyDiT(torch.nn.Module):
        pass

    fake = types.SimpleNamespace(model=types.SimpleNamespace(diffusion_model=TinyDiT(), model_config=None))
    plugin_host.put_value("dit", fake)
    p = sampler_prompt(plugin_host)
    p["dit"] = {"class_type": "GTexTestValue", "inputs": {"key": "dit"}}
    p["gtex"]["inputs"]["model"] = ["dit", 0]
    r = plugin_host.run_prompt(p, check=False)
    msg = r.error_summary()
    assert "needs an image diffusion model" in msg and "TinyDiT" in msg
