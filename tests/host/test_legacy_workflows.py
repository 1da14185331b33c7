"""Graphs saved before the COMBO values became short names still load: the shipped workflows as they were
(tests/data/legacy_workflows, copied from the release that saved labels such as "paper sampling (4 views)") pass
the headless checks and the real host's validator, and the quickest runs to the texture today's twin makes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from comfyui_genesistex.headless.workflows import conversion, overrides, shipped

LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy_workflows"
WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"
NAMES = sorted(p.stem for p in LEGACY.glob("*.json"))
RUN_STEPS = 2


def _load(name, api=False, folder=LEGACY):
    return json.loads((folder / "api" / f"{name}.api.json" if api else folder / f"{name}.json").read_text())


@pytest.fixture(scope="module")
def specs(plugin_host):
    return conversion.node_specs(plugin_host.node_class_mappings)


def test_the_legacy_copies_are_the_shipped_set():
    """Every workflow shipped when the COMBO labels were renamed has its copy (later ones never had labels)."""
    before_rename = sorted(n for n, v in shipped.VARIANTS.items() if v.arch not in shipped.FLOW_ARCHS and not v.pbr)
    assert NAMES == before_rename
    assert sorted(p.name for p in (LEGACY / "api").glob("*.json")) == [f"{n}.api.json" for n in NAMES]


def _labels(prompt: dict, specs) -> list[tuple[str, str, str]]:
    """(node id, input, value) of every COMBO value that is an earlier version's label."""
    return [(nid, name, value) for nid, node in prompt.items() for name, value in node["inputs"].items()
            if node["class_type"] in specs and (inp := specs[node["class_type"]].input(name)) is not None
            and not isinstance(value, list) and value in inp.legacy_values]


@pytest.mark.parametrize("name", NAMES)
def test_legacy_ui_workflow_passes_the_checks(name, specs):
    ui = _load(name)
    assert conversion.check_ui_workflow(ui, specs, machine_lists=shipped.MACHINE_LISTS) == []
    api = conversion.ui_to_api(ui, specs)
    assert api == _load(name, api=True)  # the labels pass through, as the frontend sends them
    assert len(_labels(api, specs)) >= 4  # preset, mode, shape, textures at least
    assert _labels(_load(name, api=True, folder=WORKFLOWS), specs) == []  # today's twins: values only


@pytest.mark.parametrize("name", NAMES)
def test_legacy_api_prompt_passes_the_host_validator(plugin_host, name, inputs, specs):
    """The host's own list check would refuse the labels: the nodes' VALIDATE_INPUTS take them over."""
    variant = shipped.VARIANTS[name]
    prompt = overrides.swap_loaders(_load(name, api=True), variant.arch)
    assert conversion.check_prompt(prompt, specs, shipped.MACHINE_LISTS) == []
    outputs = plugin_host.validate_prompt(prompt)
    types = {prompt[o]["class_type"] for o in outputs}
    assert {"GTexExportGLB", "Preview3D", "SaveImage", "PreviewImage"} <= types


def test_an_unknown_value_is_still_refused_by_the_host(plugin_host, inputs):
    name = "genesistex_fast_preview"
    prompt = overrides.swap_loaders(_load(name, api=True), shipped.VARIANTS[name].arch)
    cams = next(n for n in prompt.values() if n["class_type"] == "GTexCameraSet")
    cams["inputs"]["preset"] = "paper sampling (5 views)"
    from comfyui_genesistex.headless.errors import PromptValidationError

    with pytest.raises(PromptValidationError, match=r"preset must be one of paper_sampling.*'paper sampling \(5"):
        plugin_host.validate_prompt(prompt)


def test_legacy_fast_preview_runs_headless_with_tiny_models(plugin_host, inputs):
    """The quickest legacy workflow runs, every label resolved by its node, to the texture of today's twin."""
    name = "genesistex_fast_preview"
    variant = shipped.VARIANTS[name]
    # small views (the CI budget): the labels and the texture size under test do not depend on them
    prompt = overrides.apply_overrides(overrides.swap_loaders(_load(name, api=True), variant.arch),
                                       overrides.Overrides(steps=RUN_STEPS, view_size=128))
    result = plugin_host.run_prompt(prompt)
    export = next(k for k, n in prompt.items() if n["class_type"] == "GTexExportGLB")
    src = prompt[export]["inputs"]["texture"]
    texture = result.output(src[0], src[1])
    new = _load(name, api=True, folder=WORKFLOWS)
    new_sampler = next(n for n in new.values() if n["class_type"] == "GTexTextureSpaceSampler")
    assert tuple(texture.shape) == (1, new_sampler["inputs"]["texture_size"], new_sampler["inputs"]["texture_size"], 3)
    assert tuple(texture.shape) == (1, variant.texture_size, variant.texture_size, 3)
    assert bool(texture.isfinite().all())
    assert (plugin_host.output_dir / result.output(export)).is_file()


def test_an_optional_widget_added_later_takes_its_default_a_missing_required_one_is_refused(specs):
    """Reference Inpaint's min_blank and batching came after these files were saved: the frontend gives them
    their defaults, and so does the headless conversion (the API prompt leaves them out); a workflow short of a
    required widget is still refused with the counts."""
    ui = _load("genesistex_paper_sd15", folder=WORKFLOWS)
    node = next(n for n in ui["nodes"] if n["type"] == "GTexRefInpaint")
    assert node["widgets_values"][-3:] == [shipped.REFINEMENT.min_blank_percent, True, shipped.REFINEMENT.batch_overlap]
    node["widgets_values"] = node["widgets_values"][:-3]
    assert conversion.check_ui_workflow(ui, specs, machine_lists=shipped.MACHINE_LISTS) == []
    inputs = conversion.ui_to_api(ui, specs)[str(node["id"])]["inputs"]
    assert "min_blank" not in inputs and "batch_views" not in inputs and inputs["canvas"] == shipped.REFINEMENT.canvas
    node["widgets_values"] = node["widgets_values"][:-1]  # canvas, a required widget, missing too
    problems = conversion.check_ui_workflow(ui, specs, machine_lists=shipped.MACHINE_LISTS)
    assert any("GTexRefInpaint" in p and "widget values, the definition has" in p for p in problems), problems
