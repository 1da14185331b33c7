"""GTexTextureSpaceSampler in the real engine with the tiny models."""

from __future__ import annotations

import shutil

import pytest
import torch

from . import harness


@pytest.fixture(scope="module")
def inputs(plugin_host, mesh_path):
    d = plugin_host.input_dir / "3d"
    d.mkdir(exist_ok=True)
    for f in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg", "spot.obj"):
        shutil.copy(mesh_path(f), d / f)
    return d


def sampler_prompt(seed=1, steps=3, cfg=5.0, arch="sd15", control=True, control_arch=None, size=128,
                   mesh_file="3d/fuze.obj", control_uncond=False, views="0, 90, 180, 270"):
    p = {
        "ckpt": {"class_type": "GTexTestTinyCheckpoint", "inputs": {"seed": 0, "arch": arch}},
        "pos": {"class_type": "CLIPTextEncode", "inputs": {"text": "a painted can", "clip": ["ckpt", 1]}},
        "neg": {"class_type": "CLIPTextEncode", "inputs": {"text": "blurry", "clip": ["ckpt", 1]}},
        "mesh": {"class_type": "GTexLoadMesh", "inputs": {"mesh_file": mesh_file}},
        "uv": {"class_type": "GTexUVUnwrap", "inputs": {"mesh": ["mesh", 0], "mode": "keep existing if valid",
                                                        "texture_size": 256, "padding": 2, "resolution": 0,
                                                        "brute_force": False, "chart_iterations": 1}},
        "cams": {"class_type": "GTexCameraSet", "inputs": {"preset": "custom (lists below)", "elevations": "0",
                                                           "azimuths": views, "projection": "perspective",
                                                           "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1,
                                                           "width": size, "height": size}},
        "sched": {"class_type": "GTexDynamicAlignSchedule", "inputs": {
            "shape": "paper (weak, strong mid-term, weak)", "low": 0.1, "high": 0.9, "rise_end": 0.3,
            "fall_start": 0.7, "values": "0.5", "preview_steps": 20}},
        "gtex": {"class_type": "GTexTextureSpaceSampler", "inputs": {
            "model": ["ckpt", 0], "positive": ["pos", 0], "negative": ["neg", 0], "vae": ["ckpt", 2],
            "mesh": ["uv", 0], "cameras": ["cams", 0], "schedule": ["sched", 0], "seed": seed, "steps": steps,
            "cfg": cfg, "eta": 1.0, "control_strength": 1.0, "control_start": 0.0, "control_end": 1.0,
            "control_uncond": control_uncond, "view_size": 0, "latent_texture_size": 0, "texture_size": 128,
            "merge_temperature": 1.0}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["gtex", 0]}},
    }
    if control:
        p["cnet"] = {"class_type": "GTexTestTinyControlNet", "inputs": {"seed": 0, "arch": control_arch or arch}}
        p["gtex"]["inputs"]["control_net"] = ["cnet", 0]
    return p


def test_sampler_graph_runs(plugin_host, inputs):
    r = plugin_host.run_prompt(sampler_prompt())
    texture, coverage, views, hints = (r.output("gtex", k) for k in range(4))
    assert texture.shape == (1, 128, 128, 3) and coverage.shape == (1, 128, 128)
    assert views.shape == (4, 128, 128, 3) and hints.shape == (4, 128, 128, 3)
    assert torch.isfinite(texture).all() and float(texture.min()) >= 0 and float(texture.max()) <= 1
    assert 0.05 < float(coverage.mean()) < 1.0  # fuze's charts fill about a third of its atlas
    # progress: one update per step
    assert any(total == 3 for _, total in r.progress)
    plot = r.output("sched", 1)
    assert plot.shape[0] == 1 and plot.shape[-1] == 3


def test_seed_determinism(plugin_host, inputs):
    a = plugin_host.run_prompt(sampler_prompt(seed=5)).output("gtex", 0)
    b = plugin_host.run_prompt(sampler_prompt(seed=5)).output("gtex", 0)
    c = plugin_host.run_prompt(sampler_prompt(seed=6)).output("gtex", 0)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_cfg_one_without_uncond(plugin_host, inputs):
    r = plugin_host.run_prompt(sampler_prompt(cfg=1.0))
    assert torch.isfinite(r.output("gtex", 0)).all()


def test_sdxl_architecture(plugin_host, inputs):
    r = plugin_host.run_prompt(sampler_prompt(arch="sdxl"))
    assert r.output("gtex", 0).shape == (1, 128, 128, 3)


def test_sdxl_controlnet_on_sd15_model_refused(plugin_host, inputs):
    r = plugin_host.run_prompt(sampler_prompt(arch="sd15", control_arch="sdxl"), check=False)
    msg = r.error_summary()
    assert "does not match the model" in msg and "SDXL-type" in msg and "SD15" in msg


def test_mesh_outside_views(plugin_host, inputs):
    """A top view through the hole of a ring sees no surface: a clear error before sampling."""
    import trimesh

    trimesh.creation.torus(1.0, 0.2).export(inputs / "ring.obj")
    p = sampler_prompt(mesh_file="3d/ring.obj", views="0")
    p["uv"]["inputs"]["mode"] = "always xatlas"
    p["cams"]["inputs"].update({"elevations": "0", "projection": "orthographic", "ortho_scale": 0.3})  # along the ring axis (+Z)
    r = plugin_host.run_prompt(p, check=False)
    assert "outside every camera view" in r.error_summary()


def test_bad_view_size(plugin_host, inputs):
    p = sampler_prompt()
    p["gtex"]["inputs"]["view_size"] = 100
    r = plugin_host.run_prompt(p, check=False)
    assert "multiple of 8" in r.error_summary()
