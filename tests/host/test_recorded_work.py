"""The model work we publish is the work the nodes make the host do: the shipped paper workflow runs with tiny
models and a recorder in front of each stage's model (every call's batch x latent height x width), and the record
equals each node's ``info`` output and the oracle pipeline's count at the same settings (views, texture, steps,
the shipped refinement settings, the UV layout the workflow's unwrap makes). No inpainting canvas is larger than
the compact one."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from comfyui_genesistex.gtex_core.refine import canvas as gcanvas
from comfyui_genesistex.headless.testing import recorded_work
from comfyui_genesistex.headless.workflows import overrides

WORKFLOW = Path(__file__).resolve().parents[2] / "workflows" / "api" / "genesistex_paper_sd15.api.json"
STEPS = 2


@pytest.mark.parametrize("view_size, texture_size", [(128, 512), (128, 1024), (256, 512), (256, 1024)])
def test_recorded_work_is_the_info_and_the_oracles(plugin_host, inputs, mesh_path, view_size, texture_size):
    prompt = overrides.swap_loaders(json.loads(WORKFLOW.read_text()), "sd15_lite")
    prompt = overrides.apply_overrides(prompt, overrides.Overrides(view_size=view_size, texture_size=texture_size,
                                                                   steps=STEPS, mesh="3d/spot.obj"))
    prompt, tags = recorded_work.recorded_prompt(prompt, f"{view_size}/{texture_size}")
    records = plugin_host.node_class_mappings["GTexTestRecordModel"].RECORDS
    for t in tags.values():
        records.pop(t, None)
    result = plugin_host.run_prompt(prompt)
    expected = recorded_work.oracle_work(mesh_path("spot.obj"), view_size, texture_size, STEPS)
    cw, ch = gcanvas.canvas_half_size(view_size, view_size, "compact")
    for nid, t in tags.items():
        stage, info_index = recorded_work.STAGES[prompt[nid]["class_type"]]
        recorded = recorded_work.work_of(records[t])
        info = re.search(r"(\d+) model calls, ([\d,]+) latent pixels", result.output(nid, info_index))
        assert recorded == (int(info[1]), int(info[2].replace(",", ""))), (stage, info[0])
        assert recorded == expected[stage], (stage, recorded, expected[stage])
        if stage == "inpainting":  # [reference | view] canvases, never larger than the compact one
            assert all(h * w <= (ch // 8) * (2 * cw // 8) for _, h, w in records[t]), sorted(set(records[t]))
