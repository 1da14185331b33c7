"""The shipped UI workflows in the real ComfyUI frontend (headless Chromium): they load with no missing-node
dialog, our nodes' widgets and links render as saved, the prompt the frontend builds is our API twin, they queue
and finish (tiny-model loaders swapped in), and our nodes are found in the node search under "GenesisTex"."""

from __future__ import annotations

import json
import time
from pathlib import Path

import host_features
import pytest

from comfyui_genesistex.headless.engine import locate
from comfyui_genesistex.headless.workflows import conversion, overrides, shipped

from .conftest import artifacts_dir

WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"
NAMES = sorted(shipped.VARIANTS)
#: Loaded, rendered and converted in the browser (the frontend's prompt must equal the API twin), not queued:
#: tests/host/test_workflows.py runs those twins. Few-step: the paper graph plus a ModelSamplingDiscrete node and
#: other settings (a queued run at 512² costs minutes of CI). SDXL: the queued run at its 1024² views took 14 min
#: of a 2-core CI machine; the host test runs its twin at reduced views.
#: PBR: the paper graph (queued above) plus the material stage, whose run needs a Marigold pipeline folder; its
#: headless twin runs in tests/host/test_workflows.py with a tiny one written there.
LOAD_ONLY = {"genesistex_fewstep_sd15", "genesistex_paper_sdxl", "genesistex_pbr_sd15"}

_WAIT_APP = """
const done = arguments[arguments.length - 1];
const t0 = Date.now();
(function poll() {
  const app = window.app || (window.comfyAPI && window.comfyAPI.app && window.comfyAPI.app.app);
  if (app && app.graph && window.LiteGraph && Object.keys(LiteGraph.registered_node_types).length > 50) {
    window.__gtexApp = app; done(true);
  } else if (Date.now() - t0 > 110000) { done(false); } else { setTimeout(poll, 250); }
})();
"""

_LOAD = """
const [wf, done] = [arguments[0], arguments[arguments.length - 1]];
const app = window.__gtexApp;
app.loadGraphData(wf).then(() => setTimeout(() => {
  const nodes = app.graph._nodes.map(n => ({
    id: n.id, type: n.type, title: n.title,
    widgets: (n.widgets || []).map(w => ({name: w.name, value: w.value, type: w.type})),
    inputs: (n.inputs || []).map(i => ({name: i.name, type: i.type, link: i.link})),
    outputs: (n.outputs || []).map(o => ({name: o.name, type: o.type, links: o.links})),
  }));
  const links = [];
  const store = app.graph.links;
  const all = store instanceof Map ? Array.from(store.values()) : Object.values(store || {});
  for (const l of all) { if (l) links.push([l.id, l.origin_id, l.origin_slot, l.target_id, l.target_slot, l.type]); }
  const registered = {};
  for (const t of wf.nodes.map(n => n.type)) {
    const cls = LiteGraph.registered_node_types[t];
    registered[t] = cls ? (cls.category || (cls.nodeData && cls.nodeData.category) || "") : null;
  }
  done({nodes, links, registered, text: document.body.innerText});
}, 1500)).catch(e => done({error: String(e)}));
"""

_FIT = """
// Fit the whole graph into the window (overview screenshot).
const app = window.__gtexApp, c = app.canvas, ns = app.graph._nodes;
let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
for (const n of ns) { x0 = Math.min(x0, n.pos[0]); y0 = Math.min(y0, n.pos[1] - 80);
  x1 = Math.max(x1, n.pos[0] + n.size[0]); y1 = Math.max(y1, n.pos[1] + n.size[1]); }
const [w, h] = [c.canvas.width, c.canvas.height];
const scale = Math.min(w / (x1 - x0), h / (y1 - y0)) * 0.95;
c.ds.scale = scale; c.ds.offset = [-x0 + 0.02 * w / scale, -y0 + 0.02 * h / scale];
c.setDirty(true, true); c.draw(true, true);
"""

_TO_PROMPT = """
const done = arguments[arguments.length - 1];
window.__gtexApp.graphToPrompt().then(p => done(JSON.parse(JSON.stringify(p.output))))
  .catch(e => done({error: String(e)}));
"""

_QUEUE = """
const done = arguments[arguments.length - 1];
const app = window.__gtexApp;
Promise.resolve(app.queuePrompt(0, 1)).then(() => setTimeout(() => done({
  nodeErrors: app.lastNodeErrors || null, text: document.body.innerText}), 1000))
  .catch(e => done({error: String(e)}));
"""

#: What a user does to try a workflow quickly: every "steps" widget set to 1, every camera set to 128², every texture
#: size to 256 (the run proves the UI's graph queues and runs on the server; the prompt sent with the shipped values
#: is compared to the API twin before this; tests/host/test_workflows.py runs the shipped sizes).
_QUICK_SETTINGS = """
const app = window.__gtexApp;
let changed = 0;
const limits = {steps: 1, texture_size: 256};
for (const node of app.graph._nodes) {
  for (const w of node.widgets || []) {
    if (typeof w.value !== "number") continue;
    if (w.name in limits) { w.value = Math.min(w.value, limits[w.name]); changed++; }
    if (node.type === "GTexCameraSet" && (w.name === "width" || w.name === "height")) { w.value = 128; changed++; }
  }
}
app.graph.setDirtyCanvas(true, true);
return changed;
"""


def _ui(name):
    return json.loads((WORKFLOWS / f"{name}.json").read_text())


@pytest.fixture(scope="module")
def page(browser, comfy_server):
    browser.get(comfy_server.url + "/")
    assert browser.execute_async_script(_WAIT_APP), "the ComfyUI frontend did not start:\n" + comfy_server.log_tail()
    time.sleep(2)  # what the frontend opens on a first visit (v0.3.75: the Templates browser) comes up after the app
    _close_dialogs(browser)
    return browser


def _close_dialogs(page) -> None:
    """Close what a frontend puts over the canvas: v0.3.75's greets a first visit with the Templates browser, and a
    loaded workflow may raise its missing-models dialog (PrimeVue dialogs: their header's close button)."""
    for _ in range(3):
        left = page.execute_script("""
          document.querySelectorAll('.p-dialog-close-button, .p-dialog-header-close, '
            + '.p-dialog button:has(i.pi-times), .p-dialog button:has([class*="lucide--x"])').forEach(b => b.click());
          return document.querySelectorAll('.p-dialog').length;""")
        time.sleep(0.5)
        if not left:
            return


def _input_names(server, class_type: str) -> set:
    if class_type in conversion.VIRTUAL_NODES:
        return set()
    info = server.get(f"/object_info/{class_type}")[class_type]["input"]
    return {name for section in ("required", "optional") for name in (info.get(section) or {})}


def _missing_node_dialog(text: str) -> bool:
    t = text.lower()
    return "following node types were not found" in t or "missing node types" in t


def _wait_for_history(server, before: set, timeout: float) -> tuple[str, dict]:
    deadline = time.time() + timeout
    while time.time() < deadline:
        history = server.get("/history")
        new = [k for k in history if k not in before]
        for k in new:
            entry = history[k]
            status = entry.get("status") or {}
            if status.get("completed") or status.get("status_str") in ("success", "error"):
                return k, entry
            if not status and entry.get("outputs"):
                return k, entry
        queue = server.get("/queue")
        if not new and not queue.get("queue_running") and not queue.get("queue_pending") and time.time() > \
                deadline - timeout + 30:
            raise AssertionError("nothing was queued or run:\n" + server.log_tail())
        time.sleep(2)
    raise AssertionError(f"the prompt did not finish in {timeout} s:\n" + server.log_tail())


@pytest.mark.parametrize("name", NAMES)
def test_workflow_loads_renders_and_runs(page, comfy_server, name):
    ui = overrides.swap_loaders_ui(_ui(name), shipped.VARIANTS[name].arch)
    state = page.execute_async_script(_LOAD, ui)
    assert "error" not in state, state.get("error")
    assert not _missing_node_dialog(state["text"]), state["text"][:2000]
    assert all(cat is not None for cat in state["registered"].values()), state["registered"]
    for t, cat in state["registered"].items():
        if t.startswith("GTex") and not t.startswith("GTexTest"):
            assert cat.startswith("GenesisTex"), (t, cat)

    # every node came up with its saved title, widget values and links
    loaded = {n["id"]: n for n in state["nodes"]}
    assert sorted(loaded) == sorted(n["id"] for n in ui["nodes"])
    for saved in ui["nodes"]:
        node = loaded[saved["id"]]
        assert node["type"] == saved["type"]
        assert node["title"] == saved.get("title", node["title"])
        # the node's own widgets (frontend extensions may add viewers or buttons of their own, e.g. Preview3D's)
        names = _input_names(comfy_server, saved["type"]) | {"control_after_generate"}
        values = [w["value"] for w in node["widgets"] if w["name"] in names or saved["type"] == "Note"]
        assert values == saved["widgets_values"], (saved["type"], node["widgets"])
        for i, inp in enumerate(saved["inputs"]):
            if inp["link"] is not None:
                assert node["inputs"][i]["link"] == inp["link"], (saved["type"], inp["name"])
    assert sorted(map(tuple, state["links"])) == sorted(map(tuple, ui["links"]))
    _close_dialogs(page)
    # 100 % zoom at the graph's origin (the old frontend keeps the previous graph's zoom across loads)
    page.execute_script("const c = window.__gtexApp.canvas; c.ds.scale = 1; c.ds.offset = [40, 110];"
                        "c.setDirty(true, true); c.draw(true, true);")
    time.sleep(0.5)
    shot = artifacts_dir() / f"{name}_loaded.png"
    page.save_screenshot(str(shot))
    assert shot.stat().st_size > 20_000
    page.execute_script(_FIT)
    time.sleep(0.5)
    page.save_screenshot(str(artifacts_dir() / f"{name}_overview.png"))

    # the prompt the frontend sends is our API twin (tiny loaders swapped the same way)
    sent = page.execute_async_script(_TO_PROMPT)
    assert "error" not in sent, sent
    expected = overrides.swap_loaders(json.loads((WORKFLOWS / "api" / f"{name}.api.json").read_text()),
                                     shipped.VARIANTS[name].arch)
    # (inputs the node does not define are dropped by the server: v0.3.64's frontend adds Preview3D's "image")
    defined = {k: _input_names(comfy_server, v["class_type"]) for k, v in sent.items()}
    assert {k: (v["class_type"], {i: x for i, x in v["inputs"].items() if i in defined[k]})
            for k, v in sent.items()} == {k: (v["class_type"], v["inputs"]) for k, v in expected.items()}

    if name in LOAD_ONLY:
        return
    if shipped.VARIANTS[name].arch in shipped.FLOW_ARCHS and "ModelSamplingFlux" not in comfy_server.get(
            "/object_info/ModelSamplingFlux"):
        return  # loaded and converted above; the March 2024 engine has no FLUX/SD3 classes to run it
    # queue it from the UI (quick settings) and wait until the server has run it
    assert page.execute_script(_QUICK_SETTINGS) >= 1
    before = set(comfy_server.get("/history"))
    queued = page.execute_async_script(_QUEUE)
    assert "error" not in queued, queued
    assert not queued["nodeErrors"], queued["nodeErrors"]
    prompt_id, entry = _wait_for_history(comfy_server, before, timeout=1800)
    status = entry.get("status") or {}
    assert status.get("status_str", "success") == "success", json.dumps(status)[:3000]
    export_id = next(k for k, v in expected.items() if v["class_type"] == "GTexExportGLB")
    glb = entry["outputs"][export_id]["3d"][0]
    assert (comfy_server.workdir / "output" / glb["subfolder"] / glb["filename"]).is_file()
    time.sleep(1.5)
    _close_dialogs(page)
    page.execute_script(_FIT)
    time.sleep(0.5)
    page.save_screenshot(str(artifacts_dir() / f"{name}_finished.png"))


def test_node_search_finds_genesistex_nodes(page):
    """Double-click the empty canvas, type "GenesisTex" in the search box: our nodes are offered."""
    from selenium.webdriver.common.action_chains import ActionChains

    page.execute_async_script(_LOAD.replace("app.loadGraphData(wf)", "app.loadGraphData({nodes: [], links: [], "
                                                                      "groups: [], version: 0.4, extra: {}, "
                                                                      "config: {}, last_node_id: 0, "
                                                                      "last_link_id: 0})"), {"nodes": []})
    _close_dialogs(page)
    canvas = page.find_element("css selector", "#graph-canvas")  # not the minimap's canvas (newer frontends)
    ActionChains(page).move_to_element_with_offset(canvas, 0, 0).double_click().perform()
    time.sleep(1.0)
    box = page.switch_to.active_element
    box.send_keys("GenesisTex")
    time.sleep(2.0)
    text = page.execute_script("""
      const parts = [];
      for (const sel of ['.litesearchbox', '[role="listbox"]', '.p-autocomplete-overlay',
                         '.comfy-vue-node-search-container', '.node-search-box']) {
        document.querySelectorAll(sel).forEach(e => parts.push(e.innerText));
      }
      return parts.join('\\n');""")
    page.save_screenshot(str(artifacts_dir() / "node_search.png"))
    offered = [n for n in ("GenesisTex Load Mesh", "GenesisTex Texture-Space Sampler", "GenesisTex Export GLB",
                           "GenesisTex Reference Inpaint", "GenesisTex Camera Set") if n in text]
    assert len(offered) >= 3, text[:2000]


def test_missing_models_dialog_offers_the_workflow_downloads(page, comfy_server):
    """Opened unchanged on a machine without the models, the workflow's loaders name their files with download
    addresses: the frontend's missing-models dialog lists them as downloadable (frontends that have it)."""
    if not page.execute_script("return window.__COMFYUI_FRONTEND_VERSION__ || null"):
        host_features.feature_missing(locate.host_version(comfy_server.comfy),
                                      "frontend with a missing-models dialog (the March 2024 one is legacy)")
    if not page.execute_script("const s = window.__gtexApp.extensionManager && window.__gtexApp.extensionManager"
                               ".setting; return !s || s.get('Comfy.Workflow.ShowMissingModelsWarning') !== false"):
        pytest.skip("the missing-models warning is switched off in this profile")
    _close_dialogs(page)  # only this workflow's dialog on screen
    state = page.execute_async_script(_LOAD, _ui("genesistex_paper_sd15"))
    assert "error" not in state, state.get("error")
    page.save_screenshot(str(artifacts_dir() / "missing_models_dialog.png"))
    text = state["text"]
    _close_dialogs(page)
    for directory, name in (("checkpoints", shipped.SD15_CHECKPOINT),
                            ("controlnet", shipped.SD15_DEPTH_CONTROLNET)):
        assert f"{directory} / {name}" in text, text[:3000]
    assert "Download not allowed" not in text and "Only allowed suffixes" not in text, text[:3000]
