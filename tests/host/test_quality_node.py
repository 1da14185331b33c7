"""GTexTextureQuality in the engine: maps and report of a real texture, and its input checks."""

from __future__ import annotations

import pytest

from .harness import PromptExecutionError
from .test_geometry_graph import geometry_prompt


def quality_prompt(host, coverage_size=None, views=True):
    p = geometry_prompt(host, preset="custom")  # 2 views: azimuth 0 and 90
    p["3"]["inputs"]["elevations"] = "0"
    p["3"]["inputs"]["azimuths"] = "0, 30"
    p["8"] = {"class_type": "GTexTextureQuality", "inputs": {"mesh": ["2", 0], "texture": ["4", 0]}}
    if views:
        p["8"]["inputs"].update(views=["5", 3], cameras=["3", 0])
    if coverage_size:
        p["9"] = {"class_type": "SolidMask", "inputs": {"value": 1.0, "width": coverage_size,
                                                          "height": coverage_size}}
        p["8"]["inputs"]["coverage"] = ["9", 0]
    p["10"] = {"class_type": "PreviewImage", "inputs": {"images": ["8", 1]}}
    return p


def test_quality_node_maps_and_report(plugin_host, inputs):
    cls = plugin_host.node_class_mappings["GTexTextureQuality"]
    assert cls.CATEGORY == "GenesisTex/quality"
    result = plugin_host.run_prompt(quality_prompt(plugin_host, coverage_size=1024))
    cov_map, seam_map, text = (result.output("8", k) for k in range(3))
    assert cov_map.shape == seam_map.shape == (1, 1024, 1024, 3)
    assert "coverage: 100.0 % of the surface" in text and "seams: ratio" in text
    assert "view disagreement" in text and "(2 view pairs)" in text
    assert "unseen:" not in text


def test_quality_node_refuses_a_mask_of_another_size(plugin_host, inputs):
    with pytest.raises(PromptExecutionError, match=r"coverage must be a MASK of shape \(1, 1024, 1024\)"):
        plugin_host.run_prompt(quality_prompt(plugin_host, coverage_size=64))


def test_quality_node_needs_views_and_cameras_together(plugin_host, inputs):
    p = quality_prompt(plugin_host, views=False)
    p["8"]["inputs"]["views"] = ["5", 3]
    with pytest.raises(PromptExecutionError, match="connect both 'views' and 'cameras'"):
        plugin_host.run_prompt(p)
