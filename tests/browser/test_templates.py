"""The shipped workflows in ComfyUI's template browser, through the real server's own routes (no Chromium needed).

Hosts since mid 2025 list ``custom_nodes/<pack>/workflows/*.json`` at ``/api/workflow_templates`` and serve the
folder at ``/api/workflow_templates/<pack>/``; the March 2024 CI host has neither, so there the layout test in
tests/core/test_layout.py stands in (run this one with ``GTEX_COMFYUI_PATH`` pointing at a current ComfyUI).
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import pytest

from comfyui_genesistex.headless.engine import locate
from comfyui_genesistex.headless.workflows import files, shipped


def _fetch(server, path: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(server.url + path, timeout=20) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, b"", ""


@pytest.fixture(scope="module")
def templates(comfy_server):
    status, body, _ = _fetch(comfy_server, "/api/workflow_templates")
    if status == 404:
        pytest.skip("this ComfyUI has no template browser route (/api/workflow_templates)")
    assert status == 200, comfy_server.log_tail()
    return json.loads(body)


def test_every_shipped_workflow_is_listed_and_no_api_twin(templates):
    ours = templates.get(locate.PLUGIN_DIR_NAME)
    assert ours is not None, f"{locate.PLUGIN_DIR_NAME} not among {sorted(templates)}"
    assert sorted(ours) == sorted(shipped.VARIANTS)
    assert not [n for n in ours if n.endswith(".api")]


def test_every_listed_template_opens_with_its_thumbnail(comfy_server, templates):
    for name in templates[locate.PLUGIN_DIR_NAME]:
        status, body, _ = _fetch(comfy_server, f"/api/workflow_templates/{locate.PLUGIN_DIR_NAME}/{name}.json")
        assert status == 200, name
        ui = json.loads(body)
        assert ui["nodes"] and ui == json.loads((files.WORKFLOWS_DIR / f"{name}.json").read_text())
        status, body, _ = _fetch(comfy_server, f"/api/workflow_templates/{locate.PLUGIN_DIR_NAME}/{name}.jpg")
        assert status == 200 and body[:3] == b"\xff\xd8\xff", name  # a JPEG
