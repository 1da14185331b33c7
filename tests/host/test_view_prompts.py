"""GTexViewPrompts in the real engine: each view's cross-attention sees its own prompt, in camera order and in both
CFG chunks; the refiners give each of their cameras the prompt of its direction; an IP-Adapter-style attn2 patch
composes with the style consistency."""

from __future__ import annotations

import pytest
import torch

from comfyui_genesistex.headless.workflows import PromptBuilder

from . import harness

SAMPLING = "0, 90, 180, 270"  # front, side, back, side


def _graph(host, *, view_prompts=True, probe=None, style=False, refine=False, seed=1, probe_first=False,
           refine_probe=None):
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    ckpt = g.add("ckpt", "GTexTestTinyCheckpoint", seed=0, arch="sd15")
    model = ckpt[0]
    if probe is not None and probe_first:
        model = g.add("probe", "GTexTestRecordAttn2", model=model, **probe)[0]
    if style:
        model = g.add("style", "GTexStyleConsistency", model=model)[0]
    if probe is not None and not probe_first:
        model = g.add("probe", "GTexTestRecordAttn2", model=model, **probe)[0]
    mesh = g.add("mesh", "GTexLoadMesh", mesh_file="3d/fuze.obj")
    uv = g.add("uv", "GTexUVUnwrap", mesh=mesh, texture_size=256, padding=2)
    cams = g.add("cams", "GTexCameraSet", preset="custom", elevations="0", azimuths=SAMPLING,
                 width=128, height=128)
    if view_prompts:
        pos = g.add("vp", "GTexViewPrompts", clip=ckpt[1], cameras=cams, text="a painted can", back="its label")
    else:
        pos = g.add("pos", "CLIPTextEncode", text="a painted can", clip=ckpt[1])
    neg = g.add("neg", "CLIPTextEncode", text="blurry", clip=ckpt[1])
    sched = g.add("sched", "GTexDynamicAlignSchedule")
    gtex = g.add("gtex", "GTexTextureSpaceSampler", model=model, positive=pos[0], negative=neg, vae=ckpt[2],
                 mesh=uv, cameras=cams, schedule=sched, seed=seed, steps=2, cfg=5.0, texture_size=128)
    out = gtex
    if refine:
        icams = g.add("icams", "GTexCameraSet", preset="paper_img2img", width=128, height=128)
        if refine_probe is not None:  # the refiner's calls alone
            model = g.add("refine_probe", "GTexTestRecordAttn2", model=model, **refine_probe)[0]
        out = g.add("refine", "GTexImg2ImgRefine", model=model, positive=pos[0], negative=neg, vae=ckpt[2], mesh=uv,
                    texture=gtex[0], cameras=icams, steps=2)
    g.add("sink", "GTexTestSink", value=out)
    if view_prompts:
        g.add("sink_vp", "GTexTestSink", value=pos[1])
    return g.prompt()


def _records(host, key):
    return host.node_class_mappings["GTexTestRecordAttn2"].RECORDS[key]


def _table(result):
    """The EncodedViewPrompts GTexViewPrompts stored in its CONDITIONING."""
    (cond, opts), = result.output("vp", 0)
    return cond, opts["gtex_view_prompts"]


def _neg(host):
    r = host.run_prompt({
        "ckpt": {"class_type": "GTexTestTinyCheckpoint", "inputs": {"seed": 0, "arch": "sd15"}},
        "neg": {"class_type": "CLIPTextEncode", "inputs": {"text": "blurry", "clip": ["ckpt", 1]}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["neg", 0]}},
    })
    return r.output("neg", 0)[0][0]


def test_each_view_gets_its_prompt_in_both_cfg_chunks(plugin_host, inputs):
    r = plugin_host.run_prompt(_graph(plugin_host, probe={"key": "views", "mode": "patch"}))
    cond, table = _table(r)
    assert cond.shape[0] == 4
    # every direction is encoded, also those the sampling cameras lack: the refiners paint top and bottom views
    assert set(table.cond) == {"front", "side", "back", "top", "bottom"}
    assert r.output("vp", 1).splitlines()[2] == "view 2 (0, 180) back: a painted can, its label"
    expected = [table.cond[d][0] for d in ("front", "side", "back", "side")]
    assert torch.equal(cond[1], cond[3]) and not torch.equal(cond[0], cond[2])
    neg = _neg(plugin_host)[0]
    calls = _records(plugin_host, "views")
    assert calls
    chunks_seen = set()
    for call in calls:
        ctx, chunks = call["context"], call["chunks"]
        assert ctx.shape[0] == 4 * len(chunks)
        for j, kind in enumerate(chunks):
            rows = ctx[4 * j:4 * j + 4]
            chunks_seen.add(kind)
            if kind == 0:  # cond: view k's own prompt
                for k in range(4):
                    torch.testing.assert_close(rows[k], expected[k].float())
            else:  # uncond: the one negative prompt, shared
                for k in range(4):
                    torch.testing.assert_close(rows[k], neg.float())
    assert chunks_seen == {0, 1}


def test_refiner_gives_each_camera_the_prompt_of_its_direction(plugin_host, inputs):
    r = plugin_host.run_prompt(_graph(plugin_host, refine_probe={"key": "refine", "mode": "patch"}, refine=True))
    _, table = _table(r)
    by_direction = {d: table.cond[d][0].float() for d in ("front", "side", "back")}
    directions, mixed, last = [], False, None
    for call in _records(plugin_host, "refine"):  # one per cross-attention call
        ctx, chunks = call["context"], call["chunks"]
        views = ctx.shape[0] // len(chunks)
        rows = ctx[chunks.index(0) * views:(chunks.index(0) + 1) * views]  # the cond chunk: a row per view
        found = []
        for row in rows:
            match = [d for d, c in by_direction.items() if torch.allclose(row, c)]
            assert len(match) == 1
            found.append(match[0])
        mixed |= len(set(found)) > 1
        if found == last:  # the same batch's next attention call or step
            continue
        last = found
        for d in found:
            if not directions or directions[-1] != d:
                directions.append(d)
    # the paper's img2img order: back, back-left, back-right, the sides, the front pair, the front
    assert directions == ["back", "side", "front"]
    assert mixed  # views that do not interact share a call, each with the prompt of its own direction


def test_a_batch_that_matches_no_camera_set_is_refused(plugin_host):
    from comfyui_genesistex.gtex_core.render import cameras as gcam

    conditioning = harness.plugin_module(plugin_host, "nodes._conditioning")
    checks = harness.plugin_module(plugin_host, "nodes._checks")
    cams = gcam.make_camera_set(gcam.preset_views("img2img"), 64, 64)
    batch = [[torch.zeros(3, 77, 64), {"pooled_output": torch.zeros(3, 64)}]]
    with pytest.raises(checks.NodeInputError, match="holds 3 prompts, and the node paints 8 views"):
        conditioning.for_batch(batch, cams, [0], "GTexImg2ImgRefine", "positive")
    with pytest.raises(checks.NodeInputError, match="GTexViewPrompts"):
        conditioning.for_views(batch, cams, "GTexTextureSpaceSampler", "positive")
    # one prompt per camera: each call takes its row, pooled output included
    per_view = [[torch.arange(8.0)[:, None, None].expand(8, 77, 64), {"pooled_output": torch.arange(8.0)[:, None]}]]
    (cond, opts), = conditioning.for_batch(per_view, cams, [5], "GTexImg2ImgRefine", "positive")
    assert cond.shape == (1, 77, 64) and float(cond[0, 0, 0]) == 5.0 and float(opts["pooled_output"][0, 0]) == 5.0
    assert per_view[0][0].shape[0] == 8  # the input is not changed


@pytest.mark.parametrize("adapter_first", [False, True], ids=["adapter-after-style", "adapter-before-style"])
def test_ip_adapter_style_patch_composes_with_style_consistency(plugin_host, inputs, adapter_first):
    """attn2 replace patches on every block (as IP-Adapter installs them) run on all N views of every call beside
    the style consistency's attn1 patch, whichever is applied first, and both change the texture."""
    both = plugin_host.run_prompt(_graph(plugin_host, view_prompts=False, style=True, probe_first=adapter_first,
                                         probe={"key": "ip", "mode": "ip-adapter", "weight": 1.0}))
    calls = _records(plugin_host, "ip")
    assert calls and all(c["batch"] == 4 * len(c["chunks"]) for c in calls)
    style_only = plugin_host.run_prompt(_graph(plugin_host, view_prompts=False, style=True))
    adapter_only = plugin_host.run_prompt(_graph(plugin_host, view_prompts=False,
                                                 probe={"key": "ip2", "mode": "ip-adapter", "weight": 1.0}))
    a, b, c = (x.output("gtex", 0) for x in (both, style_only, adapter_only))
    assert float((a - b).abs().mean()) > 1e-3  # the image prompt acts under style consistency
    assert float((a - c).abs().mean()) > 1e-3  # the style consistency acts beside the image prompt
