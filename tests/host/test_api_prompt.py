"""PromptBuilder: API prompts from the host's node definitions (defaults filled in, bad inputs refused)."""

from __future__ import annotations

import pytest

from comfyui_genesistex.headless.errors import WorkflowError
from comfyui_genesistex.headless.workflows import Output, PromptBuilder


@pytest.fixture()
def g(plugin_host):
    return PromptBuilder.for_nodes(plugin_host.node_class_mappings)


def test_defaults_come_from_the_node_definition(plugin_host, g):
    g.add("cams", "GTexCameraSet", width=128)
    inputs = g.prompt()["cams"]["inputs"]
    spec = plugin_host.node_class_mappings["GTexCameraSet"].INPUT_TYPES()["required"]
    assert inputs["width"] == 128 and inputs["fov"] == spec["fov"][1]["default"]
    assert inputs["preset"] == spec["preset"][0][0]  # a COMBO without default: its first choice
    assert set(inputs) == set(spec)  # every widget present, nothing invented


def test_links_by_node_index_and_name(g):
    mesh = g.add("m", "GTexLoadMesh", mesh_file="3d/fuze.obj")
    g.add("uv", "GTexUVUnwrap", mesh=mesh)
    g.add("r", "GTexRenderViews", mesh=Output("uv", 0), cameras=g.add("c", "GTexCameraSet").out("cameras"))
    p = g.prompt()
    assert p["uv"]["inputs"]["mesh"] == ["m", 0] and p["r"]["inputs"]["cameras"] == ["c", 0]
    assert "texture" not in p["r"]["inputs"]  # optional sockets stay unset


def test_bad_inputs_are_refused_with_the_node_named(g):
    with pytest.raises(WorkflowError, match=r"GTexCameraSet has no inputs \['widht'\]"):
        g.add("a", "GTexCameraSet", widht=64)
    with pytest.raises(WorkflowError, match="projection: 'fisheye' is not one of"):
        g.add("b", "GTexCameraSet", projection="fisheye")
    with pytest.raises(WorkflowError, match=r"GTexUVUnwrap.mesh is required .* GTEX_MESH link"):
        g.add("c", "GTexUVUnwrap")
    with pytest.raises(WorkflowError, match="not defined on this host"):
        g.add("d", "NoSuchNode")
    g.add("e", "GTexCameraSet")
    with pytest.raises(WorkflowError, match="used twice"):
        g.add("e", "GTexCameraSet")
    with pytest.raises(WorkflowError, match="has 2 outputs, not slot 5"):
        g.add("f", "GTexCameraSet")[5]


def test_prompt_is_a_copy_and_set_changes_inputs(g):
    cams = g.add("c", "GTexCameraSet")
    first = g.prompt()
    first["c"]["inputs"]["width"] = 8
    g.set(cams, height=256)
    again = g.prompt()
    assert again["c"]["inputs"]["width"] == 512 and again["c"]["inputs"]["height"] == 256
    with pytest.raises(WorkflowError, match="no input 'hieght'"):
        g.set(cams, hieght=1)


def test_a_built_prompt_validates_in_the_host(plugin_host, g, inputs):
    mesh = g.add("m", "GTexLoadMesh", mesh_file="3d/fuze.obj")
    cams = g.add("c", "GTexCameraSet", width=64, height=64)
    views = g.add("r", "GTexRenderViews", mesh=mesh, cameras=cams)
    g.add("p", "PreviewImage", images=views[0])
    assert plugin_host.validate_prompt(g.prompt()) == ["p"]
