"""The shipped workflows (workflows/*.json): they match the node definitions, the UI and API twins agree, they
name only core and GenesisTex nodes, and each runs to completion in the real engine with the tiny models."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import gltf_clients
import host_features
import pytest

from comfyui_genesistex.headless.workflows import conversion, overrides, shipped

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host

WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"
NAMES = sorted(shipped.VARIANTS)
#: Runs whose graphs take minutes on a CPU even with tiny models (SDXL: 13 + 8 refinement views on a larger
#: canvas): `-m "not slow"` leaves them out of a quick local loop; CI runs them.
RUNS = [pytest.param(n, marks=pytest.mark.slow) if "sdxl" in n else n for n in NAMES]
#: Workflows whose run uses smaller views than they ship with. Few-step: the paper graph with other settings. SDXL:
#: at its 1024² views this one test ran 20+ min of CI; at 128² its graph and SDXL conditioning (pooled output, size
#: inputs) are still what runs. Paper SD1.5: 128² (the CI budget; the fast preview runs at its shipped 512²).
#: Steps of every sampling and refinement stage in the headless runs.
RUN_STEPS = 2
REDUCED_VIEWS = {"genesistex_fewstep_sd15": 128, "genesistex_paper_sdxl": 128, "genesistex_retexture_region": 128,
                 "genesistex_paper_sd15": 128, "genesistex_flux": 128, "genesistex_sd35": 128,
                 "genesistex_pbr_sd15": 128}
#: SDXL runs 1 step per stage: its 13 + 8 refinement views on the double-width canvas cost minutes of CI per step,
#: and every node, view and model call (pooled output, size inputs) runs at any step count.
STEPS = {"genesistex_paper_sdxl": 1}
#: SDXL's 2048² texture: its bakes over 21 views were most of the test's time at any view size.
REDUCED_TEXTURE = {"genesistex_paper_sdxl": 512, "genesistex_flux": 512, "genesistex_sd35": 512,
                   "genesistex_pbr_sd15": 512}


def skip_without_flow_models(plugin_host, variant) -> None:
    """Skip a run of a flow-matching workflow on a host without the families' classes (the March 2024 engine)."""
    import comfy.supported_models

    if variant.arch in shipped.FLOW_ARCHS and not hasattr(comfy.supported_models, "Flux"):
        host_features.feature_missing(plugin_host.version, f"FLUX/SD3 model classes (to run {variant.name})")


def _load(name, api=False):
    return json.loads((WORKFLOWS / "api" / f"{name}.api.json" if api else WORKFLOWS / f"{name}.json").read_text())


@pytest.fixture(scope="module", autouse=True)
def marigold(plugin_host):
    """The PBR workflow's Material and Normal Estimate models: tiny random-weight Marigold pipelines under the
    folder names the workflow names, in the host's models/marigold (removed afterwards; a folder there already is
    left alone)."""
    import shutil

    from comfyui_genesistex.headless.testing import tiny_marigold

    root = Path(plugin_host.comfy_path) / "models" / "marigold"
    made = []
    for name, kind in ((shipped.MARIGOLD_APPEARANCE, "appearance"), (shipped.MARIGOLD_NORMALS, "normals")):
        if not (root / name).exists():
            made.append(tiny_marigold.write_tiny_marigold(root / name, kind))
    yield root
    for target in made:
        shutil.rmtree(target, ignore_errors=True)


@pytest.fixture(scope="module")
def specs(plugin_host):
    return conversion.node_specs(plugin_host.node_class_mappings)


@pytest.fixture(scope="module")
def allowed_types(plugin_host):
    """Core nodes (builtins of the host) and ours, plus the frontend's Note; never the test-only nodes."""
    from comfyui_genesistex import NODE_CLASS_MAPPINGS as ours

    core = {t for t, c in plugin_host.node_class_mappings.items()
            if not getattr(c, "RELATIVE_PYTHON_MODULE", "").startswith("custom_nodes")
            and not t.startswith("GTexTest") and t not in ours}
    if plugin_host.node_class_mappings.get("Preview3D").__name__ == "Preview3DStandIn":
        core.add("Preview3D")  # core since 2025; the old CI host runs it through the stand-in
    return core | set(ours) | {"Note"}


def test_every_variant_is_shipped_in_both_formats():
    assert sorted(p.name for p in WORKFLOWS.glob("*.json")) == sorted(f"{n}.json" for n in NAMES)
    assert sorted(p.name for p in (WORKFLOWS / "api").glob("*.json")) == sorted(f"{n}.api.json" for n in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_painting_nodes_get_view_aware_prompts(name):
    """Every node that paints views takes its positive prompt from GTexViewPrompts over the sampling cameras (so
    the back view is not asked for the front's features), and the defaults the issue chose are the workflow's."""
    prompt = _load(name, api=True)
    painters = {k: n for k, n in prompt.items()
                if n["class_type"] in ("GTexTextureSpaceSampler", "GTexRefInpaint", "GTexImg2ImgRefine")}
    assert painters
    for node in painters.values():
        source = prompt[node["inputs"]["positive"][0]]
        assert source["class_type"] == "GTexViewPrompts"
        cams = prompt[source["inputs"]["cameras"][0]]
        assert cams["inputs"]["preset"] == "paper_sampling"
    sampler = next(n for n in painters.values() if n["class_type"] == "GTexTextureSpaceSampler")
    assert sampler["inputs"]["merge_temperature"] == 0.05 and sampler["inputs"]["align_temperature"] == 1.0
    for node in painters.values():
        if node["class_type"] != "GTexTextureSpaceSampler":
            assert node["inputs"]["eta"] == 1.0


@pytest.mark.parametrize("name", NAMES)
def test_files_are_what_the_generator_writes(plugin_host, name):
    """Regenerating from headless/workflows/shipped.py with this host's node definitions changes nothing (run
    scripts/make_workflows.py after changing a node's inputs)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_workflows", WORKFLOWS.parent / "scripts" / "make_workflows.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    files = mod.render_all(plugin_host)
    assert files[f"{name}.json"] == (WORKFLOWS / f"{name}.json").read_text()
    assert files[f"api/{name}.api.json"] == (WORKFLOWS / "api" / f"{name}.api.json").read_text()


@pytest.mark.parametrize("name", NAMES)
def test_ui_workflow_matches_node_definitions(name, specs, allowed_types):
    ui = _load(name)
    problems = conversion.check_ui_workflow(ui, specs, allowed_types, shipped.MACHINE_LISTS)
    assert problems == []
    assert any(n["type"] == "Preview3D" for n in ui["nodes"])
    assert any(n["type"] == "Note" for n in ui["nodes"])
    titled = [n for n in ui["nodes"] if n["type"] != "Note"]
    assert all(n.get("title") for n in titled), "every node carries a stage title"
    # every non-note node sits inside a titled group (stages are framed)
    for n in titled:
        x, y = n["pos"]
        assert any(g["bounding"][0] <= x and g["bounding"][1] <= y
                   and x + n["size"][0] <= g["bounding"][0] + g["bounding"][2]
                   and y + n["size"][1] <= g["bounding"][1] + g["bounding"][3] for g in ui["groups"]), n["title"]


@pytest.mark.parametrize("name", NAMES)
def test_api_twin_is_the_ui_workflow_converted(name, specs):
    assert conversion.ui_to_api(_load(name), specs) == _load(name, api=True)


@pytest.mark.parametrize("name", NAMES)
def test_api_twin_validates_in_the_host(plugin_host, name, inputs):
    """The real validator accepts the API twin once the model loaders are the tiny ones."""
    variant = shipped.VARIANTS[name]
    outputs = plugin_host.validate_prompt(overrides.swap_loaders(_load(name, api=True), variant.arch))
    types = {_load(name, api=True)[o]["class_type"] for o in outputs}
    assert {"GTexExportGLB", "Preview3D", "SaveImage", "PreviewImage"} <= types


def test_checker_catches_broken_workflows(specs, allowed_types):
    ui = _load("genesistex_fast_preview")
    sampler = next(n for n in ui["nodes"] if n["type"] == "GTexTextureSpaceSampler")

    bad = copy.deepcopy(ui)
    next(n for n in bad["nodes"] if n["id"] == sampler["id"])["widgets_values"].pop()
    assert any("widget values" in p for p in conversion.check_ui_workflow(bad, specs, allowed_types))

    bad = copy.deepcopy(ui)
    next(n for n in bad["nodes"] if n["type"] == "PreviewImage")["type"] = "SomeOtherPackNode"
    assert any("neither a core nor a GenesisTex node" in p
               for p in conversion.check_ui_workflow(bad, specs, allowed_types))

    bad = copy.deepcopy(ui)  # a link whose type disagrees with the output it leaves
    link = next(lk for lk in bad["links"] if lk[5] == "GTEX_MESH")
    link[5] = "IMAGE"
    assert any("typed 'IMAGE'" in p for p in conversion.check_ui_workflow(bad, specs, allowed_types))

    bad = copy.deepcopy(ui)  # a required socket left unconnected
    node = next(n for n in bad["nodes"] if n["id"] == sampler["id"])
    mesh_in = next(i for i in node["inputs"] if i["name"] == "mesh")
    bad["links"] = [lk for lk in bad["links"] if lk[0] != mesh_in["link"]]
    mesh_in["link"] = None
    problems = conversion.check_ui_workflow(bad, specs, allowed_types)
    assert any("required input 'mesh'" in p for p in problems)
    with pytest.raises(conversion.WorkflowError, match="required inputs \\['mesh'\\]"):
        conversion.ui_to_api(bad, specs)

    bad = copy.deepcopy(ui)  # a COMBO value the node does not offer
    cams = next(n for n in bad["nodes"] if n["type"] == "GTexCameraSet")
    cams["widgets_values"][0] = "paper sampling (5 views)"
    assert any("is not one of" in p for p in conversion.check_ui_workflow(bad, specs, allowed_types))


@pytest.mark.parametrize("name", RUNS)
def test_workflow_runs_headless_with_tiny_models(plugin_host, inputs, name):
    """The API twin, with only the model loaders swapped, runs to completion; the texture has the workflow's size,
    the GLB is written and reloads with the texture, Preview3D gets its path."""
    import numpy as np
    import trimesh
    from PIL import Image

    variant = shipped.VARIANTS[name]
    skip_without_flow_models(plugin_host, variant)
    prompt = overrides.swap_loaders(_load(name, api=True), variant.arch)
    changed = {k for k in prompt if prompt[k] != _load(name, api=True)[k]}
    assert {prompt[k]["class_type"] for k in changed} == {"GTexTestTinyCheckpoint", "GTexTestTinyControlNet"}
    view_size = REDUCED_VIEWS.get(name, variant.view_size)
    if view_size != variant.view_size:  # the graph's structure is under test; the paper run covers full sizes
        prompt = overrides.apply_overrides(prompt, overrides.Overrides(view_size=view_size))
    # 2 steps per stage: every node, every view and every model call of a step still run (the CI budget; the
    # step loops themselves are tested with their own step counts in the sampler and refiner tests)
    prompt = overrides.apply_overrides(prompt, overrides.Overrides(steps=STEPS.get(name, RUN_STEPS)))
    texture_size = REDUCED_TEXTURE.get(name, variant.texture_size)
    if texture_size != variant.texture_size:
        prompt = overrides.apply_overrides(prompt, overrides.Overrides(texture_size=texture_size))

    result = plugin_host.run_prompt(prompt)
    by_type = {}
    for nid, node in prompt.items():
        by_type.setdefault(node["class_type"], []).append(nid)
    src = prompt[by_type["GTexExportGLB"][0]]["inputs"]["texture"]
    texture = result.output(src[0], src[1])
    assert tuple(texture.shape) == (1, texture_size, texture_size, 3)
    assert bool(texture.isfinite().all())

    glb_rel = result.output(by_type["GTexExportGLB"][0])
    glb = plugin_host.output_dir / glb_rel
    assert glb.is_file() and glb_rel.startswith(f"GenesisTex/{name}")
    assert result.outputs[by_type["Preview3D"][0]]["result"][0] == glb_rel
    gltf_clients.assert_valid(glb)
    mesh = trimesh.load(glb, force="mesh")
    assert mesh.visual.uv is not None and len(mesh.visual.uv) == len(mesh.vertices)
    tree = json.loads(glb.read_bytes()[20:20 + int.from_bytes(glb.read_bytes()[12:16], "little")])
    # NORMAL written: viewers shade it smooth, not faceted
    assert all("NORMAL" in p["attributes"] for m in tree["meshes"] for p in m["primitives"])
    if variant.pbr:  # the material: albedo as base colour, metallic-roughness and normal maps with its frame
        [material] = tree["materials"]
        assert "metallicRoughnessTexture" in material["pbrMetallicRoughness"] and "normalTexture" in material
        assert all("TANGENT" in p["attributes"] for m in tree["meshes"] for p in m["primitives"])
        est, nest = by_type["GTexMaterialEstimate"][0], by_type["GTexNormalEstimate"][0]
        assert src[0] in by_type["GTexBakeViews"] and prompt[src[0]]["inputs"]["images"] == [est, 0]
        export_inputs = prompt[by_type["GTexExportGLB"][0]]["inputs"]
        assert prompt[export_inputs["normal"][0]]["inputs"]["images"] == [nest, 0]  # the estimated normals
    if name == "genesistex_paper_sd15":  # spot, smooth and unwrapped: Blender imports every face smooth-shaded
        [spot] = gltf_clients.blender_import(glb)["meshes"].values()
        assert spot["smooth_share"] == 1.0 and list(spot["materials"].values())[0] is not None
    tex = np.asarray(mesh.visual.material.baseColorTexture)
    assert tex.shape[:2] == (texture_size, texture_size)

    saved = result.outputs[by_type["SaveImage"][0]]["images"][0]
    png = plugin_host.output_dir / saved["subfolder"] / saved["filename"]
    assert Image.open(png).size == (texture_size, texture_size)
    # the render of the result (the re-texture workflow also renders the mesh's own texture first)
    render_id = next(k for k in by_type["GTexRenderViews"] if prompt[k]["inputs"].get("texture") == src)
    renders = result.output(render_id, 3)
    assert renders.shape[0] == (8 if variant.refine else 4)
    assert renders.shape[1:3] == (view_size, view_size)
