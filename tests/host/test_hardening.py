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
