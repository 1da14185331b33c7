"""A real ComfyUI server (the host's own main.py, --cpu, a free loopback port) with GenesisTex and the tiny-model
nodes installed, and headless Chromium (Debian's chromium + chromium-driver, driven by Selenium) on its frontend.

Skipped when Chromium, its driver or Selenium are missing, unless ``GTEX_REQUIRE_BROWSER`` is set (CI sets it).
Screenshots go to ``$GTEX_ARTIFACTS_DIR`` (default ``<repo>/test-artifacts``)/browser.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from comfyui_genesistex.headless.engine import locate
from comfyui_genesistex.headless.errors import HostNotFoundError
from comfyui_genesistex.headless.testing import comfy_servers

REPO = Path(__file__).resolve().parents[2]
REQUIRE_ENV = "GTEX_REQUIRE_BROWSER"
CHROMIUM = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
CHROMEDRIVER = ("/usr/bin/chromedriver", "/usr/lib/chromium/chromedriver")


def _missing(what: str):
    if os.environ.get(REQUIRE_ENV, "") not in ("", "0"):
        pytest.fail(f"{what} (and ${REQUIRE_ENV} is set, so the browser test may not be skipped)", pytrace=False)
    pytest.skip(what)


def artifacts_dir() -> Path:
    d = Path(os.environ.get("GTEX_ARTIFACTS_DIR", REPO / "test-artifacts")) / "browser"
    d.mkdir(parents=True, exist_ok=True)
    return d


# package scope: the server and Chromium stop after tests/browser (kept for the whole session, they took a fifth
# of a CPU from every later test)
@pytest.fixture(scope="package")
def comfy_server(tmp_path_factory, mesh_path):
    try:
        comfy = locate.find_comfyui_path()
    except HostNotFoundError as exc:
        _missing(str(exc))
    work = tmp_path_factory.mktemp("comfy_server")
    (work / "input" / "3d").mkdir(parents=True)
    shutil.copy(mesh_path("spot.obj"), work / "input" / "3d" / "spot.obj")
    for name in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg"):  # the re-texture workflow's mesh (own texture)
        shutil.copy(mesh_path(name), work / "input" / "3d" / name)
    try:
        with comfy_servers.comfy_server(work, comfy) as server:
            assert server.get("/object_info/GTexLoadMesh", timeout=10), server.log_tail()
            yield server
    except comfy_servers.ServerStartError as exc:
        pytest.fail(str(exc), pytrace=False)
    finally:
        if (work / "server.log").is_file():
            shutil.copy(work / "server.log", artifacts_dir() / "server.log")


@pytest.fixture(scope="package")
def browser(comfy_server, tmp_path_factory):
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _missing("selenium is not installed (pip install selenium)")
    binary = next((p for p in CHROMIUM if os.path.exists(p)), None)
    driver_path = next((p for p in CHROMEDRIVER if os.path.exists(p)), None)
    if not binary or not driver_path:
        _missing("Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = binary
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage", "--window-size=1920,1080",
                 f"--user-data-dir={tmp_path_factory.mktemp('chromium_profile')}"):
        opts.add_argument(flag)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    # An explicit driver path: Selenium then never tries to fetch one.
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=opts)
    driver.set_script_timeout(120)
    try:
        yield driver
    finally:
        driver.quit()
