"""Two real ComfyUI servers on loopback (the CI host's main.py, --cpu) with GenesisTex and the tiny-model nodes,
for batches over the servers' HTTP API. Package scope: they stop after tests/remote."""

from __future__ import annotations

import shutil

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


@pytest.fixture
def items_csv(tmp_path, mesh_path):
    """Four items: two OBJ meshes with their MTL (and a texture), two prompts each."""
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    for name in ("fuze.obj", "fuze.obj.mtl", "fuze uv.jpg", "ico4uv.obj", "ico4uv.mtl"):
        shutil.copy(mesh_path(name), meshes / name)
    table = tmp_path / "items.csv"
    rows = [f"meshes/{m},{p} {m.split('.')[0]},{k}" for k, (m, p) in enumerate(
        (m, p) for m in ("fuze.obj", "ico4uv.obj") for p in ("a red", "a blue"))]
    table.write_text("mesh,prompt,seed\n" + "\n".join(rows) + "\n")
    return table
