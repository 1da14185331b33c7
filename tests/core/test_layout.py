"""The repository layout ComfyUI's template browser and the Comfy Registry rely on (checked without a host: the
March 2024 CI host has no template route; tests/browser/test_templates.py asks a current server)."""

import json
from pathlib import Path

from comfyui_genesistex.headless.workflows import shipped

REPO = Path(__file__).resolve().parents[2]
# the folder names app/custom_node_manager.py of current ComfyUI serves templates from; the first one found wins
TEMPLATE_FOLDER_NAMES = ("example_workflows", "example", "examples", "workflow", "workflows")


def test_workflows_is_the_only_template_folder():
    assert [n for n in TEMPLATE_FOLDER_NAMES if (REPO / n).exists()] == ["workflows"]


def test_templates_are_ui_workflows_with_thumbnails():
    names = sorted(shipped.VARIANTS)
    assert sorted(p.stem for p in (REPO / "workflows").glob("*.json")) == names
    for name in names:
        ui = json.loads((REPO / "workflows" / f"{name}.json").read_text())
        assert "nodes" in ui and "links" in ui, f"{name}.json is not a UI workflow"
        thumb = (REPO / "workflows" / f"{name}.jpg").read_bytes()
        assert thumb[:3] == b"\xff\xd8\xff", f"{name}.jpg is not a JPEG"


def test_api_twins_live_in_a_subfolder():
    for name in shipped.VARIANTS:
        api = json.loads((REPO / "workflows" / "api" / f"{name}.api.json").read_text())
        assert api and all("class_type" in node for node in api.values())


def test_the_published_archive_leaves_development_material_out():
    ignored = {line.strip() for line in (REPO / ".comfyignore").read_text().splitlines()
               if line.strip() and not line.startswith("#")}
    assert {"tests/", "benchmarks/", ".ci/", "test-artifacts/", ".host/", ".venv/"} <= ignored
    # what users need stays in: the nodes, the core, the workflows and their thumbnails, the demo mesh, the docs
    assert not ignored & {"nodes/", "gtex_core/", "headless/", "workflows/", "assets/", "docs/"}


# The frontend's missing-models dialog (ComfyUI frontend 1.27, MissingModelsWarning) downloads only from these
# sources and only files with these suffixes; it reads a loader's properties.models entries whose name is one of
# the node's widget values.
_ALLOWED_SOURCES = ("https://huggingface.co/", "https://civitai.com/")
_ALLOWED_SUFFIXES = (".safetensors", ".sft")
_LOADER_DIRECTORIES = {"CheckpointLoaderSimple": "checkpoints", "ControlNetLoader": "controlnet"}


def test_loaders_carry_download_hints_the_frontend_accepts():
    hinted = 0
    for name in shipped.VARIANTS:
        ui = json.loads((REPO / "workflows" / f"{name}.json").read_text(encoding="utf-8"))
        for node in ui["nodes"]:
            if node["type"] not in _LOADER_DIRECTORIES:
                continue
            value = node["widgets_values"][0]
            models = node["properties"].get("models", [])
            if value not in shipped.MODEL_SOURCES:
                assert models == [], f"{name}: {value} has a hint but no known source"
                continue
            assert [m["name"] for m in models] == [value], f"{name}: the hint must name the loader's file"
            (hint,) = models
            assert hint["directory"] == _LOADER_DIRECTORIES[node["type"]]
            assert hint["url"].startswith(_ALLOWED_SOURCES) and hint["name"].endswith(_ALLOWED_SUFFIXES)
            assert hint["url"].rsplit("/", 1)[-1] == value  # the file downloaded is the file the loader names
            hinted += 1
    # every SD1.5 and SDXL loader but the LCM checkpoint: 2 (paper SD1.5) + 2 (SDXL) + 2 (fast) + 1 (few-step) +
    # 2 (re-texture) + 2 (PBR)
    assert hinted == 11


def _registry_check():
    import importlib.util

    spec = importlib.util.spec_from_file_location("check_registry", REPO / "scripts" / "check_registry.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pyproject_passes_the_registry_metadata_check():
    import tomllib

    check = _registry_check()
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    assert check.metadata_problems(pyproject) == []
    assert (REPO / "assets" / "icon.png").is_file()
    # no address nobody owns: the publisher gives them, and publishing without them is refused
    assert "urls" not in pyproject["project"] and "Icon" not in pyproject["tool"]["comfy"]
    publishing = " | ".join(check.metadata_problems(pyproject, publishing=True))
    assert "Repository is missing" in publishing and "Icon must be an https address" in publishing


def test_the_stated_comfyui_range_ends_at_the_newest_tested_host():
    import tomllib
    from packaging.specifiers import SpecifierSet

    from comfyui_genesistex.headless.engine import host_api

    spec = SpecifierSet(tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["comfy"]["requires-comfyui"])
    newest = ".".join(map(str, host_api.NEWEST_TESTED))
    major, minor, patch = host_api.NEWEST_TESTED
    assert spec.contains(newest) and spec.contains("0.3.64") and spec.contains("0.1.0")
    assert not spec.contains(f"{major}.{minor}.{patch + 1}")
    assert newest in host_api.SUPPORTED_RANGE


def test_registry_check_names_what_is_wrong():
    import copy

    import tomllib

    check = _registry_check()
    good = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    good["project"]["urls"] = {"Repository": "https://github.com/someone/pack", "Issues": "https://x.example/i",
                               "Documentation": "https://x.example/d"}
    good["tool"]["comfy"]["Icon"] = "https://raw.githubusercontent.com/someone/pack/main/assets/icon.png"
    assert check.metadata_problems(good, publishing=True) == []
    cases = {
        ("project", "name"): ("ComfyUI--tex", ["should not contain 'ComfyUI'", "single '-'"]),
        ("project", "version"): ("1.0", ["must be X.Y.Z"]),
        ("tool", "comfy", "requires-comfyui"): ("at least 0.3", ["not a version specifier"]),
        ("tool", "comfy", "Icon"): ("https://raw.githubusercontent.com/someone/pack/main/x.png",
                                    ["x.png, which is not in the repository"]),
    }
    for path, (value, expected) in cases.items():
        bad = copy.deepcopy(good)
        node = bad
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
        problems = " | ".join(check.metadata_problems(bad))
        for text in expected:
            assert text in problems, (path, problems)
    bad = copy.deepcopy(good)
    del bad["project"]["urls"]["Repository"]
    assert any("Repository is missing" in p for p in check.metadata_problems(bad, publishing=True))
    assert not any("Repository" in p for p in check.metadata_problems(bad))


def test_published_files_leave_out_what_comfyignore_names():
    check = _registry_check()
    rels = {p.relative_to(REPO).as_posix() for p in check.published_files()}
    assert "nodes/mesh_nodes.py" in rels and "gtex_core/geometry/mesh.py" in rels
    assert not any(r.startswith(("tests/", "benchmarks/")) for r in rels)


def test_registry_code_scan_finds_exec_in_published_files_only(tmp_path):
    import subprocess

    check = _registry_check()
    (tmp_path / "tests").mkdir()
    (tmp_path / "plugin.py").write_text("exec('x = 1')\n")
    (tmp_path / "tests" / "helper.py").write_text("eval('1')\n")  # left out by .comfyignore: not scanned
    (tmp_path / ".comfyignore").write_text("tests/\n")
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)
    subprocess.run(["git", "add", "-A"], cwd=tmp_path, check=True)
    problems = check.code_problems(tmp_path)
    assert len(problems) == 1 and "plugin.py" in problems[0] and "S102" in problems[0]


def test_the_layout_table_is_the_packages():
    """docs/development.md's layout table is what scripts/layout_table.py makes of the package (each module's first
    docstring line); after adding, moving or redescribing a module: python scripts/layout_table.py --write."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("layout_table", REPO / "scripts" / "layout_table.py")
    layout = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(layout)
    documented = layout.document_table((REPO / "docs" / "development.md").read_text(encoding="utf-8"))
    assert documented == layout.table(), "run: python scripts/layout_table.py --write"
