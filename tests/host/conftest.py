"""Pytest fixtures for host tests.

- ``host``: a session-wide ComfyUI engine (see ``harness.py``) with the
  test-only tiny-model nodes loaded, but not the GenesisTex plugin.
- ``plugin_host``: the same engine with this repository loaded as the custom
  node package ``ComfyUI-GenesisTex`` (a load failure fails the test).

Which ComfyUI: ``$GTEX_COMFYUI_PATH`` or ``<repo>/.host/comfyui`` (installed by
``python scripts/install_host.py``). When neither exists the host tests are
skipped, unless ``GTEX_REQUIRE_HOST`` is set (to anything but "" or "0"), in
which case a missing host is an error (use that in CI).
"""

from __future__ import annotations

import os

import pytest

from . import harness

REQUIRE_ENV = "GTEX_REQUIRE_HOST"


def _host_required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def pytest_report_header(config):
    try:
        path = harness.find_comfyui_path()
    except harness.HostNotFoundError as exc:
        return f"comfyui host: none ({exc})"
    return f"comfyui host: {harness.host_version(path)} at {path}"


@pytest.fixture(scope="session")
def host(tmp_path_factory) -> harness.Host:
    """The ComfyUI engine with the tiny-model nodes (GTexTestTiny*, GTexTestValue, GTexTestSink)."""
    try:
        path = harness.find_comfyui_path()
    except harness.HostNotFoundError as exc:
        if _host_required():
            pytest.fail(f"{exc} (and ${REQUIRE_ENV} is set, so host tests may not be skipped)", pytrace=False)
        pytest.skip(str(exc))
    workdir = tmp_path_factory.mktemp("comfyui_host")
    # The tests ask for the CPU. One torch thread: tiny models gain nothing from more, and on a small shared
    # machine a second intra-op thread waiting for a busy core made every op ~10x slower (0.4 s to 30 s).
    options = harness.HostOptions(cpu=True, threads=int(os.environ.get("GTEX_TORCH_THREADS", "1")))
    host = harness.start_host(workdir, path, load_plugin=False, load_tiny_models=True, options=options)
    from . import probe_nodes  # after the host: it imports comfy

    probe_nodes.register(host)
    return host


@pytest.fixture(scope="session")
def plugin_host(host) -> harness.Host:
    """``host`` with the GenesisTex plugin loaded the way ComfyUI loads custom nodes."""
    host.load_plugin()
    return host


@pytest.fixture
def output_dir(host):
    """ComfyUI's output folder for this session (SaveImage writes here)."""
    return host.output_dir


@pytest.fixture(scope="module")
def inputs(plugin_host, mesh_path):
    """fuze.obj (+MTL, texture), Duck.glb and spot.obj in the host's input/3d folder (like core Load3D), and fuze's
    texture as input/fuze_texture.jpg for LoadImage."""
    import shutil

    d = plugin_host.input_dir / "3d"
    d.mkdir(exist_ok=True)
    for f in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg", "Duck.glb", "spot.obj"):
        shutil.copy(mesh_path(f), d / f)
    shutil.copy(mesh_path("fuze uv.jpg"), plugin_host.input_dir / "fuze_texture.jpg")
    return d
