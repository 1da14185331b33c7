"""Local re-texturing through the host with the tiny models: the file's own texture (GTexMeshTexture), a mask drawn
on a view (core SolidMask + MaskComposite) lifted by GTexEditMask, the sampler and both refiners with the edit
mask: kept texels come out bit-identical, the region is repainted."""

from __future__ import annotations

import torch

from comfyui_genesistex.headless.workflows import Output, PromptBuilder

from .test_sampler_graph import sampler_prompt


def edit_prompt(host, refine: bool = True, edit: bool = True):
    p = sampler_prompt(host, steps=2)
    del p["sink"]
    p["uv"]["inputs"]["mode"] = "keep_if_valid"  # fuze's own UVs, so its own texture applies
    g = PromptBuilder.for_nodes(host.node_class_mappings)
    g.add("own", "GTexMeshTexture", mesh=Output("uv", 0), texture_size=128)
    blank = g.add("blank", "SolidMask", value=0.0, width=128, height=128)
    stroke = g.add("stroke", "SolidMask", value=1.0, width=40, height=40)
    drawn = g.add("drawn", "MaskComposite", destination=blank, source=stroke, x=44, y=44, operation="add")
    g.add("emask", "GTexEditMask", mesh=Output("uv", 0), texture_size=128, grow=2, feather=4.0,
                  view_mask=drawn, cameras=Output("cams", 0), view_index=0)
    p.update(g.prompt())
    if edit:
        p["gtex"]["inputs"].update(texture=["own", 0], edit_mask=["emask", 0])
    sinks = {"sink": {"class_type": "GTexTestSink", "inputs": {"value": ["gtex", 0]}},
             "sink_own": {"class_type": "GTexTestSink", "inputs": {"value": ["own", 0]}},
             "sink_mask": {"class_type": "GTexTestSink", "inputs": {"value": ["emask", 0]}}}
    p.update(sinks)
    if refine:
        g = PromptBuilder.for_nodes(host.node_class_mappings)
        models = {"model": Output("ckpt", 0), "positive": Output("pos", 0), "negative": Output("neg", 0),
                  "vae": Output("ckpt", 2), "mesh": Output("uv", 0)}
        icams = g.add("icams", "GTexCameraSet", preset="custom", elevations="0, 60",
                      azimuths="45, 0", width=128, height=128)
        inpaint = g.add("inpaint", "GTexRefInpaint", **models, texture=Output("gtex", 0), coverage=Output("gtex", 1),
                        cameras=icams, seed=3, steps=2, cfg=5.0, blur_radius=4, edit_mask=Output("emask", 0))
        img2img = g.add("img2img", "GTexImg2ImgRefine", **models, texture=inpaint, cameras=Output("cams", 0),
                        strength=0.5, seed=4, steps=2, cfg=5.0, edit_mask=Output("emask", 0))
        g.add("sink_refined", "GTexTestSink", value=img2img)
        p.update(g.prompt())
    return p


def test_an_edit_repaints_the_region_and_keeps_every_other_texel(plugin_host, inputs):
    r = plugin_host.run_prompt(edit_prompt(plugin_host))
    own, charts = r.output("own", 0), r.output("own", 1)
    mask = r.output("emask", 0)[0]
    assert own.shape == (1, 128, 128, 3) and charts.shape == (1, 128, 128) and mask.shape == (128, 128)
    assert 0.02 < float(mask[charts[0] > 0.5].mean()) < 0.5  # the stroke covers part of what view 0 sees
    assert float(mask[charts[0] < 0.5].max()) == 0
    kept = mask == 0
    region = mask >= 1
    for node in ("gtex", "inpaint", "img2img"):
        tex = r.output(node, 0)[0]
        assert torch.equal(tex[kept], own[0][kept]), node  # bit-identical outside the mask
        assert float((tex[region] - own[0][region]).abs().mean()) > 0.02, node  # repainted inside
    soft = (mask > 0) & (mask < 1)
    assert bool(soft.any())  # the feathered band blends


def test_without_an_edit_mask_the_whole_texture_is_painted(plugin_host, inputs):
    r = plugin_host.run_prompt(edit_prompt(plugin_host, refine=False, edit=False))
    own, mask, tex = r.output("own", 0)[0], r.output("emask", 0)[0], r.output("gtex", 0)[0]
    kept = mask == 0
    assert float((tex[kept] - own[kept]).abs().mean()) > 0.02


def test_an_edit_needs_both_texture_and_mask(plugin_host, inputs):
    p = edit_prompt(plugin_host, refine=False)
    del p["gtex"]["inputs"]["edit_mask"]
    r = plugin_host.run_prompt(p, check=False)
    assert "texture is connected but edit_mask is not" in r.error_summary()


def test_the_file_texture_needs_the_files_uvs(plugin_host, inputs):
    p = edit_prompt(plugin_host, refine=False, edit=False)
    p["uv"]["inputs"]["mode"] = "xatlas"
    r = plugin_host.run_prompt(p, check=False)
    assert "has no texture of its own here" in r.error_summary() and "GTexUVUnwrap" in r.error_summary()


def test_a_stroke_off_the_mesh_is_refused(plugin_host, inputs):
    p = edit_prompt(plugin_host, refine=False)
    p["drawn"]["inputs"].update(x=0, y=0)
    p["stroke"]["inputs"].update(width=6, height=6)
    r = plugin_host.run_prompt(p, check=False)
    assert "covers no texel of the mesh" in r.error_summary()


def test_the_shipped_re_texture_workflow_keeps_the_rest_of_the_texture(plugin_host, inputs):
    """genesistex_retexture_region's API twin (tiny models, 128² views): the texture it exports is the mesh's own
    outside the edit mask, and repainted inside."""
    import json

    from comfyui_genesistex.headless.engine import locate
    from comfyui_genesistex.headless.workflows import overrides

    name = "genesistex_retexture_region"
    prompt = json.loads((locate.REPO_ROOT / "workflows" / "api" / f"{name}.api.json").read_text())
    prompt = overrides.apply_overrides(overrides.swap_loaders(prompt, "sd15_lite"),
                                       overrides.Overrides(view_size=128, steps=2))
    ids = {n["class_type"]: k for k, n in prompt.items()}
    r = plugin_host.run_prompt(prompt)
    own = r.output(ids["GTexMeshTexture"], 0)[0]
    mask = r.output(ids["GTexEditMask"], 0)[0]
    final = r.output(ids["GTexImg2ImgRefine"], 0)[0]
    assert own.shape == final.shape == (1024, 1024, 3)
    kept, region = mask == 0, mask >= 1
    assert 0.005 < float(region.float().mean()) < 0.3
    assert torch.equal(final[kept], own[kept])
    assert float((final[region] - own[region]).abs().mean()) > 0.02


def test_sampling_is_tied_to_the_kept_texture(plugin_host, inputs):
    """The UNet sees the existing texture where it is kept: with another existing texture (the file's, inverted)
    its inputs change there from the first step on; without an edit mask the texture input changes nothing."""
    from .probe_nodes import GTexTestRecordCalls

    def unet_inputs(invert: bool, edit: bool = True):
        p = edit_prompt(plugin_host, refine=False, edit=edit)
        p["rec"] = {"class_type": "GTexTestRecordCalls", "inputs": {"model": ["ckpt", 0], "key": "edit_tie"}}
        p["gtex"]["inputs"]["model"] = ["rec", 0]
        if invert:
            p["inv"] = {"class_type": "ImageInvert", "inputs": {"image": ["own", 0]}}
            if edit:
                p["gtex"]["inputs"]["texture"] = ["inv", 0]
            p["sink_inv"] = {"class_type": "GTexTestSink", "inputs": {"value": ["inv", 0]}}
        plugin_host.run_prompt(p)
        return [c["input"] for c in GTexTestRecordCalls.RECORDS["edit_tie"]]

    plain, inverted = unet_inputs(False), unet_inputs(True)
    assert len(plain) == len(inverted) >= 2  # 2 steps (the host may split cond and uncond into two calls)
    for a, b in zip(plain, inverted):
        assert float((a - b).abs().max()) > 1e-3  # the kept content reaches the model at every step
    untied = unet_inputs(False, edit=False), unet_inputs(True, edit=False)
    assert all(torch.equal(a, b) for a, b in zip(*untied))
