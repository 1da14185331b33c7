"""COMBO inputs with short stable values (nodes/_choices.py): each value resolves to itself, each label an earlier
version saved to its value, anything else is refused naming the node, the input, the value and the values; the
nodes give the same result for a label and its value; the headless checks take the labels too. Importable without
ComfyUI (the node classes are plain classes)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from comfyui_genesistex.gtex_core.errors import GTexError
from comfyui_genesistex.headless.workflows import conversion
from comfyui_genesistex.nodes import NODE_CLASS_MAPPINGS, _choices
from comfyui_genesistex.nodes._checks import NodeInputError
from comfyui_genesistex.nodes.camera_nodes import PRESETS, GTexCameraSet
from comfyui_genesistex.nodes.consistency_nodes import SCOPES, GTexStyleConsistency
from comfyui_genesistex.nodes.export_nodes import TEXTURES, GTexExportGLB
from comfyui_genesistex.nodes.mesh_nodes import UV_MODES, GTexUVUnwrap
from comfyui_genesistex.nodes.refine_nodes import CANVASES, GTexRefInpaint
from comfyui_genesistex.nodes.schedule_nodes import SHAPES, GTexDynamicAlignSchedule

LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy_workflows"
WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"

#: (node class, input, its Choices, the old label -> new value table this change promises)
COMBOS = [
    (GTexCameraSet, "preset", PRESETS, {
        "paper sampling (4 views)": "paper_sampling", "paper inpainting (13 views)": "paper_inpainting",
        "paper img2img (8 views)": "paper_img2img", "custom (lists below)": "custom"}),
    (GTexStyleConsistency, "attention_scope", SCOPES, {
        "all views (paper)": "all_views", "reference + neighbours": "reference_neighbours"}),
    (GTexUVUnwrap, "mode", UV_MODES, {"keep existing if valid": "keep_if_valid", "always xatlas": "xatlas",
                                      "textured_only": "textured_only"}),
    (GTexRefInpaint, "canvas", CANVASES, {"paper (reference | view)": "paper", "compact (the view's area)": "compact",
                                            "region": "region"}),
    (GTexDynamicAlignSchedule, "shape", SHAPES, {
        "paper (weak, strong mid-term, weak)": "paper", "constant": "constant", "per-step list": "per_step"}),
    (GTexExportGLB, "textures", TEXTURES, {"one atlas": "atlas", "one per object": "per_object"}),
]
IDS = [f"{cls.__name__}.{name}" for cls, name, _, _ in COMBOS]


def _entry(cls, name):
    types = cls.INPUT_TYPES()
    return {**types.get("required", {}), **types.get("optional", {})}[name]


@pytest.mark.parametrize(("cls", "name", "choices", "table"), COMBOS, ids=IDS)
class TestChoices:
    def test_values_are_short_names(self, cls, name, choices, table):
        for value in choices.values:
            assert value.isidentifier() and value == value.lower() and len(value) <= 24, value

    def test_stable_values_resolve_to_themselves(self, cls, name, choices, table):
        for value in choices.values:
            assert choices.resolve(value, cls.__name__, name) == value
            assert choices.validate(value, name) is True

    def test_each_old_label_resolves_to_its_value(self, cls, name, choices, table):
        for label, value in table.items():
            assert choices.resolve(label, cls.__name__, name) == value
            assert choices.validate(label, name) is True
        # every label the node takes is one of the table's (no silent extra aliases)
        assert set(choices.legacy) == {k for k, v in table.items() if k != v}
        assert set(table.values()) == set(choices.values)

    @pytest.mark.parametrize("given", ["paper sampling (5 views)", "", "PAPER", None, 3, ["a", 0]])
    def test_anything_else_is_refused_by_name(self, cls, name, choices, table, given):
        with pytest.raises(NodeInputError) as info:
            choices.resolve(given, cls.__name__, name)
        text = str(info.value)
        assert text.startswith(f"{cls.__name__}: {name} must be one of") and repr(given) in text
        assert all(v in text for v in choices.values)
        assert isinstance(info.value, GTexError)
        if given is not None:  # None: a linked input at validation, whose value the host knows only at run time
            message = choices.validate(given, name)
            assert isinstance(message, str) and name in message and repr(given) in message

    def test_the_input_entry(self, cls, name, choices, table):
        values, options = _entry(cls, name)
        assert values == list(choices.values) and options["default"] in values
        tooltip = options["tooltip"]
        assert all(f"{v}: " in tooltip for v in choices.values), tooltip  # each value explained
        assert options[_choices.LEGACY_OPTION] == choices.legacy
        json.dumps(cls.INPUT_TYPES())  # /object_info sends it as JSON

    def test_validate_inputs_takes_only_the_combo(self, cls, name, choices, table):
        """The host leaves the list check (and min/max) to VALIDATE_INPUTS for the inputs it names: the combo
        only (GTexExportGLB also its filename_prefix, which it checked before)."""
        import inspect

        args = inspect.getfullargspec(cls.VALIDATE_INPUTS).args[1:]
        assert args == (["filename_prefix", name] if cls is GTexExportGLB else [name])
        ok = {"filename_prefix": "GenesisTex/x"} if cls is GTexExportGLB else {}
        for given in (*choices.values, *choices.legacy):
            assert cls.VALIDATE_INPUTS(**ok, **{name: given}) is True
        assert "must be one of" in cls.VALIDATE_INPUTS(**ok, **{name: "nonsense"})


def test_choices_refuse_inconsistent_tables():
    with pytest.raises(ValueError, match="distinct"):
        _choices.Choices(("a", "a"))
    with pytest.raises(ValueError, match="map to a value"):
        _choices.Choices(("a", "b"), legacy={"old": "c"})
    with pytest.raises(ValueError, match="unknown values"):
        _choices.Choices(("a",), help={"b": "?"})
    with pytest.raises(ValueError, match="default"):
        _choices.Choices(("a",)).input("b")


def test_export_keeps_its_prefix_check():
    assert GTexExportGLB.VALIDATE_INPUTS("GenesisTex/mesh") is True  # textures left out: optional
    assert GTexExportGLB.VALIDATE_INPUTS("GenesisTex/mesh", "one per object") is True
    assert "contains '..'" in GTexExportGLB.VALIDATE_INPUTS("../outside", "atlas")
    assert "contains '..'" in GTexExportGLB.VALIDATE_INPUTS("../outside")
    assert "textures must be one of" in GTexExportGLB.VALIDATE_INPUTS("GenesisTex/mesh", "two atlases")


def test_the_headless_checks_read_the_same_option():
    assert conversion.LEGACY_VALUES_OPTION == _choices.LEGACY_OPTION


def _combo_values(prompt: dict):
    """(node id, class, input, value) of every GenesisTex COMBO value set in an API prompt."""
    for nid, node in prompt.items():
        cls = NODE_CLASS_MAPPINGS.get(node["class_type"])
        if cls is None or cls.__name__ == "GTexLoadMesh":
            continue
        types = cls.INPUT_TYPES()
        entries = {**types.get("required", {}), **types.get("optional", {})}
        for name, value in node["inputs"].items():
            if isinstance(entries[name][0], list) and not isinstance(value, list):
                yield nid, cls, name, value


#: inputs the shipped workflows changed on purpose since the legacy files (the refinement-cost round)
REFINEMENT_INPUTS = {"GTexRefInpaint": ("canvas", "min_blank", "batch_views", "batch_overlap"),
                     "GTexImg2ImgRefine": ("steps", "batch_views", "batch_overlap", "crop_views")}


def _without_refinement_settings(prompt: dict) -> dict:
    """The prompt without :data:`REFINEMENT_INPUTS`, after checking today's values are the shipped settings."""
    out = json.loads(json.dumps(prompt))
    for node in out.values():
        for inp in REFINEMENT_INPUTS.get(node["class_type"], ()):
            node["inputs"].pop(inp, None)
    return out


def test_the_shipped_workflows_use_the_measured_refinement_settings():
    from comfyui_genesistex.headless.workflows import shipped
    from comfyui_genesistex.nodes import refine_nodes

    assert refine_nodes.DEFAULT_MIN_BLANK == shipped.REFINEMENT.min_blank_percent
    for path in sorted((WORKFLOWS / "api").glob("*.api.json")):
        prompt = json.loads(path.read_text())
        for node in prompt.values():
            if node["class_type"] == "GTexRefInpaint":
                assert node["inputs"]["canvas"] == shipped.REFINEMENT.canvas, path.name
                assert node["inputs"]["min_blank"] == shipped.REFINEMENT.min_blank_percent, path.name
            if node["class_type"] in ("GTexRefInpaint", "GTexImg2ImgRefine"):
                assert node["inputs"]["batch_views"] is True, path.name
                assert node["inputs"]["batch_overlap"] == shipped.REFINEMENT.batch_overlap, path.name
            if node["class_type"] == "GTexImg2ImgRefine":
                assert node["inputs"]["crop_views"] is shipped.REFINEMENT.crop_views, path.name
            if node["class_type"] == "GTexImg2ImgRefine" and "fewstep" not in path.name:
                assert node["inputs"]["steps"] == shipped.REFINEMENT.img2img_steps, path.name


@pytest.mark.parametrize("name", sorted(p.name for p in (LEGACY / "api").glob("*.api.json")))
def test_every_value_of_the_legacy_workflows_is_taken(name):
    """The workflows shipped before the rename hold only values the nodes still take; mapped to the new values
    they are today's twins."""
    old = json.loads((LEGACY / "api" / name).read_text())
    new = json.loads((WORKFLOWS / "api" / name).read_text())
    upgraded = json.loads(json.dumps(old))
    labels = 0
    for nid, cls, inp, value in _combo_values(old):
        values, options = _entry(cls, inp)
        legacy = options.get(_choices.LEGACY_OPTION, {})
        assert value in values or value in legacy, (nid, cls.__name__, inp, value)
        labels += value in legacy
        upgraded[nid]["inputs"][inp] = legacy.get(value, value)
    assert labels >= 4  # preset, mode, shape, textures at least: the labels are what is under test
    for node in new.values():  # inputs added since, at their defaults (an old workflow runs with those)
        if node["class_type"] == "GTexExportGLB":
            assert node["inputs"].pop("keep_rig") == "strict"
    assert _without_refinement_settings(upgraded) == _without_refinement_settings(new)
    new = json.loads((WORKFLOWS / "api" / name).read_text())
    for nid, cls, inp, value in _combo_values(new):
        assert value in _entry(cls, inp)[0], (nid, cls.__name__, inp, value)  # today's twins: values only


def test_check_prompt_takes_labels_from_object_info():
    """A server's /object_info carries the labels too (remote batches check prompts against it)."""
    info = {t: {"input": json.loads(json.dumps(c.INPUT_TYPES())), "output": list(c.RETURN_TYPES),
                "output_name": list(getattr(c, "RETURN_NAMES", None) or c.RETURN_TYPES)}
            for t, c in NODE_CLASS_MAPPINGS.items() if t != "GTexLoadMesh"}
    specs = conversion.specs_from_object_info(info)
    cams = {"preset": "paper sampling (4 views)", "elevations": "0", "azimuths": "0", "projection": "perspective",
            "fov": 40.0, "distance": 0.0, "ortho_scale": 1.1, "width": 64, "height": 64}
    assert conversion.check_prompt({"1": {"class_type": "GTexCameraSet", "inputs": cams}}, specs) == []
    paper = {"1": {"class_type": "GTexCameraSet", "inputs": {**cams, "preset": "paper_sampling"}}}
    assert conversion.check_prompt(paper, specs) == []
    bad = conversion.check_prompt({"1": {"class_type": "GTexCameraSet", "inputs": {**cams, "preset": "ring"}}}, specs)
    assert len(bad) == 1 and "'ring' is not one of its values" in bad[0]
    assert specs["GTexCameraSet"].input("preset").legacy_values == PRESETS.legacy
    assert not specs["GTexCameraSet"].input("projection").accepts("paper sampling (4 views)")


# ------------------------------------------------------------------ the nodes: a label and its value, one result


CAMERA_WIDGETS = {"elevations": "30", "azimuths": "0, 120, 240", "projection": "perspective", "fov": 40.0,
                  "distance": 0.0, "ortho_scale": 1.1, "width": 64, "height": 64}


@pytest.mark.parametrize(("label", "value"), sorted(PRESETS.legacy.items()))
def test_camera_set_label_and_value_build_the_same_cameras(label, value):
    node = GTexCameraSet()
    old_cams, old_listing = node.build(label, **CAMERA_WIDGETS)
    new_cams, new_listing = node.build(value, **CAMERA_WIDGETS)
    assert old_cams == new_cams and old_listing == new_listing  # frozen dataclasses: every camera, size, name
    expected = {"paper_sampling": 4, "paper_inpainting": 13, "paper_img2img": 8, "custom": 3}[value]
    assert len(new_cams) == expected


def test_camera_set_refuses_an_unknown_preset_by_name():
    with pytest.raises(NodeInputError, match=r"GTexCameraSet: preset must be one of paper_sampling, .*'ring'"):
        GTexCameraSet().build("ring", **CAMERA_WIDGETS)


@pytest.mark.parametrize(("label", "value"), sorted(SHAPES.legacy.items()))
def test_schedule_label_and_value_give_the_same_curve(label, value):
    args = dict(low=0.1, high=0.9, rise_end=0.3, fall_start=0.7, values="0.1, 0.9, 0.2", preview_steps=12)
    old_sched, old_plot = GTexDynamicAlignSchedule().build(label, **args)
    new_sched, new_plot = GTexDynamicAlignSchedule().build(value, **args)
    assert old_sched == new_sched and torch.equal(old_plot, new_plot)
    assert torch.equal(old_sched.weights(20), new_sched.weights(20))
