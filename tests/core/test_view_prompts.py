"""gtex_core.view_prompts: camera directions and per-view prompt texts."""

from __future__ import annotations

import pytest

from comfyui_genesistex.gtex_core import cameras as gcam
from comfyui_genesistex.gtex_core import view_prompts as gvp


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
