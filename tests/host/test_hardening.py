"""Hostile and careless values through the real engine: refused with the node and input named, before the work."""

from __future__ import annotations

import math

import pytest

from . import harness
from .test_refine_graph import refine_prompt
from .test_sampler_graph import sampler_prompt

NAN, INF = math.nan, math.inf


@pytest.mark.parametrize(("node", "name", "value", "expected"), [
    ("gtex", "cfg", NAN, "GTexTextureSpaceSampler: cfg is nan"),
    ("gtex", "merge_temperature", NAN, "GTexTextureSpaceSampler: merge_temperature is nan"),
    ("gtex", "align_temperature", NAN, "GTexTextureSpaceSampler: align_temperature is nan"),
    ("inpaint", "eta", NAN, "GTexRefInpaint: eta is nan"),
    ("img2img", "strength", NAN, "GTexImg2ImgRefine: strength is nan"),
    ("cams", "distance", NAN, "GTexCameraSet: distance is nan"),
    ("cams", "azimuths", "0, nan", "azimuths: nan in '0, nan' is not a finite number"),
    ("cams", "azimuths", "0, inf", "azimuths: inf in '0, inf' is not a finite number"),
])
def test_non_finite_numbers_are_refused(plugin_host, inputs, node, name, value, expected):
    """NaN passes the host's min/max check (every comparison with it is false) and a run with it used to report
    success with a black texture."""
    p = refine_prompt(plugin_host)
    p[node]["inputs"][name] = value
    r = plugin_host.run_prompt(p, check=False)
    assert not r.success
    assert expected in r.error_summary()
    assert "export" not in r.outputs  # nothing was written


def test_infinite_float_widget_is_refused_at_validation(plugin_host, inputs):
    p = sampler_prompt(plugin_host, cfg=INF)
    with pytest.raises(harness.PromptValidationError, match="cfg"):
        plugin_host.run_prompt(p)


def test_seed_near_2_64_paints_every_view(plugin_host, inputs):
    """The refiners seed view k with seed + k: at the top of the seed widget's range that wraps, not overflows."""
    p = refine_prompt(plugin_host)
    for node in ("inpaint", "img2img"):
        p[node]["inputs"]["seed"] = 2**64 - 1
    r = plugin_host.run_prompt(p)
    assert r.output("img2img", 1).shape[0] == 2  # both img2img views were painted
    refine_nodes = harness.plugin_module(plugin_host, "nodes.refine_nodes")
    assert refine_nodes.view_seed(2**64 - 1, 1) == 0 and refine_nodes.view_seed(5, 2) == 7


def test_editing_a_companion_file_reloads_the_mesh(plugin_host, inputs, tmp_path):
    """IS_CHANGED covers the MTL and texture an OBJ names (it hashed the OBJ alone: an edited texture kept the
    stale cached mesh), and only files inside the mesh's folder."""
    import shutil

    folder = inputs / "is_changed"
    folder.mkdir(exist_ok=True)
    for f in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg"):
        shutil.copy(inputs / f, folder / f)
    load = plugin_host.node_class_mappings["GTexLoadMesh"]
    key = load.IS_CHANGED("3d/is_changed/fuze.obj")
    assert load.IS_CHANGED("3d/is_changed/fuze.obj") == key  # stable
    with open(folder / "fuze uv.jpg", "ab") as fh:
        fh.write(b"\0")
    after_texture = load.IS_CHANGED("3d/is_changed/fuze.obj")
    assert after_texture != key
    with open(folder / "fuze.obj.mtl", "a") as fh:
        fh.write("\n# edited\n")
    assert load.IS_CHANGED("3d/is_changed/fuze.obj") != after_texture


def test_links_out_of_the_input_folder_are_not_listed(plugin_host, inputs, tmp_path, mesh_path):
    outside = tmp_path / "private.obj"
    outside.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    link_out, link_in = inputs / "linked_out.obj", inputs / "linked_in.obj"
    for link, target in ((link_out, outside), (link_in, inputs / "spot.obj")):
        link.unlink(missing_ok=True)
        link.symlink_to(target)
    try:
        listed = plugin_host.node_class_mappings["GTexLoadMesh"].INPUT_TYPES()["required"]["mesh_file"][0]
        assert "3d/linked_in.obj" in listed and "3d/spot.obj" in listed
        assert "3d/linked_out.obj" not in listed
    finally:
        link_out.unlink()
        link_in.unlink()


@pytest.mark.parametrize(("prefix", "expected"), [
    ("GenesisTex/CON", "a name Windows cannot use"),
    ("GenesisTex/" + "m" * 300, "keep it to 200 bytes"),
    ("GenesisTex/%colour%", "unknown token %colour%"),
    ("../outside", "contains '..'"),
])
def test_bad_filename_prefix_is_refused_at_validation(plugin_host, inputs, prefix, expected):
    """Before the sampler runs (it used to fail with a raw OSError after the whole pipeline)."""
    p = refine_prompt(plugin_host)
    p["export"]["inputs"]["filename_prefix"] = prefix
    with pytest.raises(harness.PromptValidationError, match=expected):
        plugin_host.run_prompt(p)


def test_filename_prefix_tokens_like_core_save_nodes(plugin_host, inputs):
    import datetime

    p = refine_prompt(plugin_host)
    p["export"]["inputs"]["filename_prefix"] = "GenesisTex/%date:yyyy%/seed%GTexRefInpaint.seed%_%width%"
    r = plugin_host.run_prompt(p)
    glb = r.output("export", 0)
    assert glb.startswith(f"GenesisTex/{datetime.date.today().year}/seed3_128_") and glb.endswith(".glb")
    assert (plugin_host.output_dir / glb).is_file()


def test_free_memory_releases_the_geometry_caches(plugin_host, inputs):
    """The texel-geometry and unwrap caches hold their entries while ComfyUI holds the meshes (its node-output
    cache) and let them go when it frees memory ("Free model and node cache", ``/free``: the executor is reset)."""
    import gc

    from .test_sampler_graph import sampler_prompt

    uv = harness.plugin_module(plugin_host, "gtex_core.uv")
    render = harness.plugin_module(plugin_host, "gtex_core.render")
    uv.UNWRAP_CACHE.clear()
    render.TEXEL_CACHE.clear()
    prompt = sampler_prompt(plugin_host, steps=1)
    prompt["uv"]["inputs"]["mode"] = "xatlas"
    result = plugin_host.run_prompt(prompt, fresh_executor=False)
    assert len(uv.UNWRAP_CACHE) == 1 and len(render.TEXEL_CACHE) >= 1
    executor = result.executor
    del result
    gc.collect()
    assert len(uv.UNWRAP_CACHE) == 1  # the server's executor still holds the meshes: a rerun reuses the entries
    executor.reset()  # what ComfyUI's prompt worker does on the free_memory flag
    gc.collect()
    assert len(uv.UNWRAP_CACHE) == 0 and len(render.TEXEL_CACHE) == 0


def _available(plugin_host, monkeypatch, gigabytes):
    host_mod = harness.plugin_module(plugin_host, "nodes._host")
    monkeypatch.setattr(host_mod, "available_memory", lambda device=None: (int(gigabytes * 2**30), "system memory"))


def test_sampling_more_views_than_memory_holds_is_refused_up_front(plugin_host, inputs, monkeypatch):
    """64 views of 4096² ran until the process ran out of memory after sampling; now the sampler refuses before
    any geometry or model work, with the numbers and the setting that fits."""
    import time

    _available(plugin_host, monkeypatch, 20)
    p = sampler_prompt(plugin_host, views=", ".join(str(5.625 * k) for k in range(64)))
    p["gtex"]["inputs"]["view_size"] = 4096
    t0 = time.perf_counter()
    r = plugin_host.run_prompt(p, check=False)
    assert not r.success and time.perf_counter() - t0 < 30
    msg = r.error_summary()
    assert "GTexTextureSpaceSampler: sampling 64 views of 4096x4096" in msg
    assert "GB of system memory, and 20.0 GB is available" in msg and "lower view_size to 1024" in msg
    assert not r.progress  # no sampling step ran


def test_a_texture_larger_than_memory_holds_is_refused_up_front(plugin_host, inputs, monkeypatch):
    _available(plugin_host, monkeypatch, 4)
    p = sampler_prompt(plugin_host)
    p["gtex"]["inputs"]["texture_size"] = 8192
    r = plugin_host.run_prompt(p, check=False)
    assert not r.success
    assert "into a 8192² texture needs about 22.1 GB" in r.error_summary()
    assert "texture_size to 2048" in r.error_summary()


def test_refinement_views_larger_than_memory_holds_are_refused_up_front(plugin_host, inputs, monkeypatch):
    _available(plugin_host, monkeypatch, 2)
    p = refine_prompt(plugin_host)
    p["icams"]["inputs"].update(width=4096, height=4096)
    r = plugin_host.run_prompt(p, check=False)
    assert not r.success
    msg = r.error_summary()
    assert "GTexRefInpaint: inpainting over 3 views of 4096x4096" in msg
    assert "the cameras' view size to 1024" in msg
    assert any(total == 2 for _, total in r.progress)  # the sampler before it ran (2 steps)


def test_views_too_small_for_their_latents_say_so(plugin_host, inputs):
    """At 64² views (8x8 latents) no texel's latent footprint lies wholly on the mesh; the error used to say "no
    texel is visible from the cameras; check the cameras", which sent users after the cameras."""
    r = plugin_host.run_prompt(sampler_prompt(plugin_host, size=64), check=False)
    assert not r.success
    msg = r.error_summary()
    assert "at 64x64 views the latents are 8x8 pixels" in msg and "set view_size to 128 or more" in msg
    assert "check the cameras" not in msg
