"""The evaluation runs the users' code: the refinement nodes, with only their host side (the user's model) swapped
for the oracle models, give the oracle pipeline's stage textures bit for bit. So every figure the evaluation
publishes is a figure of the nodes' own stage code (``gtex_core.stages``)."""

from __future__ import annotations

import importlib
import sys

import pytest
import torch

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host

# the inpainting settings are the node's defaults (the shipped workflows')
CONFIG = {"view_size": 64, "texture_size": 128, "steps": 2, "inpaint_layout": "region", "inpaint_min_blank": 0.01,
          "img2img_crop": True, "batch_overlap": 0.1}


@pytest.fixture(scope="module")
def setup(plugin_host, mesh_path):
    """The host-loaded plugin's own modules (one copy of every class), the oracle pipeline's stages on Duck.glb,
    and the tiny models the nodes check their inputs with."""
    import nodes as host_nodes

    inpaint_cls = plugin_host.node_class_mappings["GTexRefInpaint"]
    root = inpaint_cls.__module__.rsplit(".nodes", 1)[0]
    oracle = importlib.import_module(f"{root}.gtex_core.evaluation.oracle")
    gcam = importlib.import_module(f"{root}.gtex_core.render.cameras")
    gloading = importlib.import_module(f"{root}.gtex_core.loading")
    mesh = oracle.evaluation_mesh(gloading.load_mesh(mesh_path("Duck.glb")))
    config = oracle.PipelineConfig(**CONFIG)
    result = oracle.run_pipeline(mesh, config)
    gt = oracle.ground_truth_texture(mesh, config.texture_size)
    model, clip, vae = plugin_host.node_class_mappings["GTexTestTinyCheckpoint"]().load(0, "sd15")
    (cond,) = host_nodes.CLIPTextEncode().encode(clip, "a duck")
    return dict(oracle=oracle, gcam=gcam, mesh=mesh, config=config, result=result, gt=gt, model=model, vae=vae,
                cond=cond, module=sys.modules[inpaint_cls.__module__], inpaint_cls=inpaint_cls,
                img2img_cls=plugin_host.node_class_mappings["GTexImg2ImgRefine"])


def _painter_swapped(monkeypatch, module, painter, calls):
    def swapped(*args, **kwargs):
        calls.append(kwargs["node"])
        return painter

    monkeypatch.setattr(module, "host_painter", swapped)


def test_inpainting_node_paints_the_oracle_stage_bit_for_bit(setup, monkeypatch):
    s = setup
    oracle, size = s["oracle"], s["config"].view_size
    sampled, inpainted = s["result"].stages[0], s["result"].stages[1]
    icams, igt = oracle.oracle_targets(s["mesh"], s["gcam"].PAPER_INPAINTING, size, s["gt"], "inpainting")
    calls: list[str] = []
    _painter_swapped(monkeypatch, s["module"], oracle.oracle_inpainter(igt), calls)
    texture, coverage, views, _, info = s["inpaint_cls"]().inpaint(
        s["model"], s["cond"], s["cond"], s["vae"], s["mesh"], sampled.texture[None], sampled.coverage[None].float(),
        icams, seed=0, steps=2, cfg=7.0, control_strength=1.0, control_uncond=True, denoise=1.0, blur_radius=8,
        reference_index=0, reference_cameras=s["result"].sampling_cameras)
    assert calls == ["GTexRefInpaint"]
    assert views.shape[0] >= 1  # it painted
    assert torch.equal(texture[0], inpainted.texture.clamp(0, 1))
    assert torch.equal(coverage[0].bool(), inpainted.coverage)
    assert not torch.equal(inpainted.texture, sampled.texture)  # the stage did something to compare


def test_img2img_node_paints_the_oracle_stage_bit_for_bit(setup, monkeypatch):
    s = setup
    oracle, config = s["oracle"], s["config"]
    inpainted, refined = s["result"].stages[1], s["result"].stages[2]
    rcams, rgt = oracle.oracle_targets(s["mesh"], s["gcam"].PAPER_IMG2IMG, config.view_size, s["gt"], "img2img")
    calls: list[str] = []
    _painter_swapped(monkeypatch, s["module"],
                     oracle.oracle_img2img(rgt, config.img2img_strength, config.img2img_drift), calls)
    texture, views, _ = s["img2img_cls"]().refine(
        s["model"], s["cond"], s["cond"], s["vae"], s["mesh"], inpainted.texture.clamp(0, 1)[None], rcams,
        strength=0.35, seed=0, steps=2, cfg=7.0, control_strength=1.0, control_uncond=True,
        histogram_matching=True, match_space="rgb")
    assert calls == ["GTexImg2ImgRefine"] and views.shape[0] == len(rcams)
    assert torch.equal(inpainted.texture, inpainted.texture.clamp(0, 1))  # the node's IMAGE is that texture
    assert torch.equal(texture[0], refined.texture.clamp(0, 1))
    assert not torch.equal(refined.texture, inpainted.texture)
