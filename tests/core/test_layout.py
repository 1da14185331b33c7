"""The repository layout ComfyUI's template browser and the Comfy Registry rely on (checked without a host: the
March 2024 CI host has no template route; tests/browser/test_templates.py asks a current server)."""

import json
from pathlib import Path

from comfyui_genesistex.headless import shipped_workflows

REPO = Path(__file__).resolve().parents[2]
# the folder names app/custom_node_manager.py of current ComfyUI serves templates from; the first one found wins
TEMPLATE_FOLDER_NAMES = ("example_workflows", "example", "examples", "workflow", "workflows")


def test_workflows_is_the_only_template_folder():
    assert [n for n in TEMPLATE_FOLDER_NAMES if (REPO / n).exists()] == ["workflows"]


def test_templates_are_ui_workflows_with_thumbnails():
    names = sorted(shipped_workflows.VARIANTS)
    assert sorted(p.stem for p in (REPO / "workflows").glob("*.json")) == names
    for name in names:
        ui = json.loads((REPO / "workflows" / f"{name}.json").read_text())
        assert "nodes" in ui and "links" in ui, f"{name}.json is not a UI workflow"
        thumb = (REPO / "workflows" / f"{name}.jpg").read_bytes()
        assert thumb[:3] == b"\xff\xd8\xff", f"{name}.jpg is not a JPEG"


def test_api_twins_live_in_a_subfolder():
    for name in shipped_workflows.VARIANTS:
        api = json.loads((REPO / "workflows" / "api" / f"{name}.api.json").read_text())
        assert api and all("class_type" in node for node in api.values())


def test_the_published_archive_leaves_development_material_out():
    ignored = {line.strip() for line in (REPO / ".comfyignore").read_text().splitlines()
               if line.strip() and not line.startswith("#")}
    assert {"tests/", "benchmarks/", ".ci/", "test-artifacts/", ".host/", ".venv/"} <= ignored
    # what users need stays in: the nodes, the core, the workflows and their thumbnails, the demo mesh, the docs
    assert not ignored & {"nodes/", "gtex_core/", "headless/", "workflows/", "assets/", "docs/"}
