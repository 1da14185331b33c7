"""Two real ComfyUI servers on loopback (the CI host's main.py, --cpu) with GenesisTex and the tiny-model nodes,
for batches over the servers' HTTP API. Package scope: they stop after tests/remote."""

from __future__ import annotations

import pytest

from comfyui_genesistex.headless.engine import locate
from comfyui_genesistex.headless.testing import comfy_servers


@pytest.fixture(scope="package")
def comfy_path():
    return locate.find_comfyui_path()


@pytest.fixture(scope="package")
def two_servers(tmp_path_factory, comfy_path):
    works = [tmp_path_factory.mktemp("server_a"), tmp_path_factory.mktemp("server_b")]
    with comfy_servers.comfy_servers(works, comfy_path) as (a, b):
        yield a, b
