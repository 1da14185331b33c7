"""gtex_core.view_prompts: camera directions and per-view prompt texts."""

from __future__ import annotations

import pytest

from comfyui_genesistex.gtex_core.diffusion import view_prompts as gvp
from comfyui_genesistex.gtex_core.render import cameras as gcam


def cam(elevation, azimuth):
    return gcam.Camera(float(elevation), float(azimuth), 3.0)


class TestDirectionRule:
    @pytest.mark.parametrize("elevation, azimuth, expected", [
        (0, 0, "front"), (0, 45, "front"), (0, -45, "front"), (0, 315, "front"), (0, 360, "front"),
        (0, 46, "side"), (0, 90, "side"), (0, 270, "side"), (0, -90, "side"), (0, 134, "side"),
        (0, 135, "back"), (0, 180, "back"), (0, -180, "back"), (0, 225, "back"), (30, 180, "back"),
        (60, 0, "front"), (60, 180, "back"), (74, 90, "side"), (75, 180, "top"), (90, 0, "top"),
        (-75, 90, "bottom"), (-90, 0, "bottom"),
    ])
    def test_default_thresholds(self, elevation, azimuth, expected):
        assert gvp.DirectionRule().direction(cam(elevation, azimuth)) == expected

    def test_thresholds_are_settings(self):
        rule = gvp.DirectionRule(top_elevation=30.0, front_half_angle=10.0)
        assert rule.direction(cam(30, 90)) == "top"
        assert rule.direction(cam(0, 20)) == "side"
        assert rule.direction(cam(0, 175)) == "back"

    @pytest.mark.parametrize("kwargs", [{"top_elevation": 0.0}, {"top_elevation": 91.0},
                                        {"front_half_angle": -1.0}, {"front_half_angle": 95.0}])
    def test_bad_thresholds(self, kwargs):
        with pytest.raises(gvp.ViewPromptError, match=next(iter(kwargs))):
            gvp.DirectionRule(**kwargs)

    def test_paper_sets(self):
        rule = gvp.DirectionRule()
        sampling = [rule.direction(c) for c in gcam.make_camera_set(gcam.preset_views("sampling"), 64, 64)]
        assert sampling == ["front", "side", "back", "side"]
        inpainting = [rule.direction(c) for c in gcam.make_camera_set(gcam.preset_views("inpainting"), 64, 64)]
        assert inpainting[0] == "top" and inpainting.count("top") == 1  # the 60-degree ring keeps its sides
        assert inpainting[-1] == "back" and inpainting[5] == "front"


class TestViewPrompts:
    def test_join(self):
        assert gvp.join_prompt("a cow, ", " front view") == "a cow, front view"
        assert gvp.join_prompt("a cow", "") == "a cow"
        assert gvp.join_prompt("", "back view") == "back view"

    def test_texts_in_camera_order(self):
        prompts = gvp.ViewPrompts("a cow", dict(gvp.DEFAULT_PHRASES, back="its tail"))
        cams = [cam(0, 180), cam(0, 0), cam(90, 0), cam(0, 90)]
        assert prompts.directions(cams) == ["back", "front", "top", "side"]
        assert prompts.texts(cams) == ["a cow, its tail", "a cow, front view", "a cow, overhead view",
                                       "a cow, side view"]

    def test_phrases_must_name_every_direction(self):
        with pytest.raises(gvp.ViewPromptError, match=r"unknown \['rear'\], missing \['back'\]"):
            gvp.ViewPrompts("x", {"front": "", "side": "", "rear": "", "top": "", "bottom": ""})


class TestBatchConditioning:
    """A refiner's batch gets one conditioning row per view, in the batch's order (inpainting paints by blank
    area, not by index), pooled outputs alike."""

    def test_rows_of_a_per_camera_entry_and_of_a_view_prompt_table(self):
        import torch

        from comfyui_genesistex.nodes import _conditioning as cond_mod

        cams = gcam.make_camera_set([(0, 0), (0, 90), (0, 180), (90, 0)], 64, 64)
        rows = torch.arange(4.0)[:, None, None].expand(4, 77, 8).clone()  # row i holds i
        pooled = torch.arange(4.0)[:, None].expand(4, 8).clone() + 10
        per_camera = [[rows, {"pooled_output": pooled, "strength": 0.5}]]
        (c, opts), = cond_mod.for_batch(per_camera, cams, [3, 1], "test", "positive")
        assert c[:, 0, 0].tolist() == [3.0, 1.0] and opts["pooled_output"][:, 0].tolist() == [13.0, 11.0]
        assert opts["strength"] == 0.5 and per_camera[0][0].shape[0] == 4  # the input is not changed
        shared = [[rows[:1], {}]]
        assert cond_mod.for_batch(shared, cams, [2, 0], "test", "positive")[0][0] is shared[0][0]
        by_direction = {d: torch.full((1, 77, 8), float(k)) for k, d in enumerate(gvp.DIRECTIONS)}
        table = cond_mod.EncodedViewPrompts(gvp.ViewPrompts("a cow"), by_direction,
                                            {d: by_direction[d][:, 0] for d in gvp.DIRECTIONS})
        (c, opts), = cond_mod.for_batch([[rows, {cond_mod.VIEW_PROMPTS_KEY: table}]], cams, [3, 2, 0], "t", "x")
        expected = [float(gvp.DIRECTIONS.index(d)) for d in ("top", "back", "front")]
        assert c[:, 0, 0].tolist() == expected and opts["pooled_output"][:, 0].tolist() == expected
        with pytest.raises(cond_mod.NodeInputError, match="holds 3 prompts, and the node paints 4 views"):
            cond_mod.for_batch([[rows[:3], {}]], cams, [0], "t", "positive")
