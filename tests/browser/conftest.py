"""A real ComfyUI server (the host's own main.py, --cpu, a free loopback port) with GenesisTex and the tiny-model
nodes installed, and headless Chromium (Debian's chromium + chromium-driver, driven by Selenium) on its frontend.

Skipped when Chromium, its driver or Selenium are missing, unless ``GTEX_REQUIRE_BROWSER`` is set (CI sets it).
Screenshots go to ``$GTEX_ARTIFACTS_DIR`` (default ``<repo>/test-artifacts``)/browser.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from comfyui_genesistex.headless import locate
from comfyui_genesistex.headless.errors import HostNotFoundError

REPO = Path(__file__).resolve().parents[2]
REQUIRE_ENV = "GTEX_REQUIRE_BROWSER"
CHROMIUM = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
CHROMEDRIVER = ("/usr/bin/chromedriver", "/usr/lib/chromium/chromedriver")


def _missing(what: str):
    if os.environ.get(REQUIRE_ENV, "") not in ("", "0"):
        pytest.fail(f"{what} (and ${REQUIRE_ENV} is set, so the browser test may not be skipped)", pytrace=False)
    pytest.skip(what)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def artifacts_dir() -> Path:
    d = Path(os.environ.get("GTEX_ARTIFACTS_DIR", REPO / "test-artifacts")) / "browser"
    d.mkdir(parents=True, exist_ok=True)
    return d


class Server:
    def __init__(self, url: str, proc: subprocess.Popen, workdir: Path, log: Path, comfy: Path):
        self.url, self.proc, self.workdir, self.log, self.comfy = url, proc, workdir, log, comfy

    def get(self, path: str, timeout: float = 10):
        import json

        with urllib.request.urlopen(self.url + path, timeout=timeout) as r:
            return json.loads(r.read().decode())

    def log_tail(self, n: int = 60) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])


# package scope: the server and Chromium stop after tests/browser (kept for the whole session, they took a fifth
# of a CPU from every later test)
@pytest.fixture(scope="package")
def comfy_server(tmp_path_factory, mesh_path):
    try:
        comfy = locate.find_comfyui_path()
    except HostNotFoundError as exc:
        _missing(str(exc))
    work = tmp_path_factory.mktemp("comfy_server")
    for d in ("input/3d", "output", "temp", "custom_nodes", "user"):
        (work / d).mkdir(parents=True, exist_ok=True)
    shutil.copy(mesh_path("spot.obj"), work / "input" / "3d" / "spot.obj")
    (work / "custom_nodes" / locate.PLUGIN_DIR_NAME).symlink_to(locate.REPO_ROOT, target_is_directory=True)
    (work / "custom_nodes" / locate.TINY_MODELS_DIR_NAME).symlink_to(locate.TINY_MODELS_DIR, target_is_directory=True)
    # extra_model_paths.yaml's custom_nodes entry adds our folder to the host's custom node search path
    (work / "extra_paths.yaml").write_text(f"gtex:\n  base_path: {work}\n  custom_nodes: custom_nodes\n")
    port = _free_port()
    cmd = [sys.executable, "main.py", "--cpu", "--listen", "127.0.0.1", "--port", str(port), "--disable-auto-launch",
           "--input-directory", str(work / "input"), "--output-directory", str(work / "output"),
           "--temp-directory", str(work / "temp"), "--extra-model-paths-config", str(work / "extra_paths.yaml")]
    if "--user-directory" in (comfy / "comfy" / "cli_args.py").read_text():
        cmd += ["--user-directory", str(work / "user")]
    log = work / "server.log"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log, "wb") as fh:
        proc = subprocess.Popen(cmd, cwd=comfy, stdout=fh, stderr=subprocess.STDOUT, env=env)
    server = Server(f"http://127.0.0.1:{port}", proc, work, log, comfy)
    try:
        deadline = time.time() + 240
        while True:
            if proc.poll() is not None:
                pytest.fail(f"ComfyUI server exited with {proc.returncode}:\n{server.log_tail()}", pytrace=False)
            try:
                info = server.get("/object_info/GTexLoadMesh", timeout=5)
                if info:
                    break
            except OSError:
                pass
            if time.time() > deadline:
                pytest.fail(f"ComfyUI server did not come up in 240 s:\n{server.log_tail()}", pytrace=False)
            time.sleep(1)
        yield server
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.copy(log, artifacts_dir() / "server.log")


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
