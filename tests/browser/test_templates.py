"""The shipped workflows in ComfyUI's template browser, through the real server's own routes (no Chromium needed).

Hosts since mid 2025 list ``custom_nodes/<pack>/workflows/*.json`` at ``/api/workflow_templates`` and serve the
folder at ``/api/workflow_templates/<pack>/``; CI runs this on today's host (v0.3.75). The March 2024 engine has
neither (the test skips there; tests/core/test_layout.py checks the folder's layout on any host).
"""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import host_features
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
        host_features.feature_missing(locate.host_version(comfy_server.comfy),
                                      "template browser route (/api/workflow_templates)")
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


_OPEN_OURS = """
const [pack, done] = [arguments[0], arguments[arguments.length - 1]];
const t0 = Date.now();
function dialog() {
  return Array.from(document.querySelectorAll('.p-dialog')).find(d => d.innerText.includes('Templates'));
}
(function poll() {
  const d = dialog();
  if (!d) {  // not opened by the first visit: open it from the sidebar as a user does
    const b = Array.from(document.querySelectorAll('button'))
      .find(b => (b.getAttribute('aria-label') || '') === 'Templates');
    if (b && !window.__gtexClicked) { b.click(); window.__gtexClicked = true; }
  } else {
    const nav = Array.from(d.querySelectorAll('*'))
      .find(e => e.children.length === 0 && e.innerText && e.innerText.trim() === pack);
    if (nav) {
      nav.click();
      setTimeout(() => {
        const cards = Array.from(d.querySelectorAll('img')).map(i => ({src: i.src, width: i.naturalWidth}));
        done({text: d.innerText, cards});
      }, 3000);
      return;
    }
  }
  if (Date.now() - t0 > 60000) {
    done({error: 'no Templates browser with ' + pack + ': ' + document.body.innerText.slice(0, 2000)});
  }
  else { setTimeout(poll, 500); }
})();
"""

_CLICK_CARD = """
const [name, done] = [arguments[0], arguments[arguments.length - 1]];
const d = Array.from(document.querySelectorAll('.p-dialog')).find(d => d.innerText.includes('Templates'));
const label = Array.from(d.querySelectorAll('*'))
  .find(e => e.children.length === 0 && e.innerText && e.innerText.trim() === name);
if (!label) { done({error: 'no card ' + name}); } else {
  label.click();
  setTimeout(() => {
    const app = window.app || (window.comfyAPI && window.comfyAPI.app && window.comfyAPI.app.app);
    done({types: app.graph._nodes.map(n => n.type),
          open: Array.from(document.querySelectorAll('.p-dialog')).map(x => x.innerText.slice(0, 200))});
  }, 4000);
}
"""


def test_the_templates_browser_shows_and_opens_our_workflows(browser, comfy_server, templates):
    """In the frontend (Workflow → Browse Templates, or the Templates browser a first visit opens): our pack is an
    entry under Extensions, its cards are the shipped workflows with their thumbnails, and a card opens its graph."""
    import time

    from .conftest import artifacts_dir

    browser.get(comfy_server.url + "/")
    time.sleep(3)
    state = browser.execute_async_script(_OPEN_OURS, locate.PLUGIN_DIR_NAME)
    assert "error" not in state, state["error"]
    browser.save_screenshot(str(artifacts_dir() / "templates_browser.png"))
    for name in shipped.VARIANTS:
        assert name in state["text"], state["text"][:3000]
    thumbs = [c for c in state["cards"] if c["width"] > 0]
    assert len(thumbs) >= len(shipped.VARIANTS), state["cards"]  # every card's JPEG decoded
    opened = browser.execute_async_script(_CLICK_CARD, "genesistex_fast_preview")
    assert "error" not in opened, opened["error"]
    ui = json.loads((files.WORKFLOWS_DIR / "genesistex_fast_preview.json").read_text())
    assert sorted(opened["types"]) == sorted(n["type"] for n in ui["nodes"]), opened
    browser.save_screenshot(str(artifacts_dir() / "templates_opened_fast_preview.png"))
