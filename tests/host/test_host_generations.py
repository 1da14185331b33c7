"""The engine drives each host the way its own main.py does: the executor and its cache as the host's options
choose them (v0.3.75's RAM-pressure cache weighs our meshes by ``get_ram_usage``), core functions restored after
packages and prompts, the progress hook feeding the host's registry; the CLI's cache options reach the host."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import subprocess
import sys

import pytest

from comfyui_genesistex.gtex_core import DEMO_MESH
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.headless.engine import host_api
from comfyui_genesistex.headless.workflows import files, overrides

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host

SMALL = overrides.Overrides(view_size=128, texture_size=256, steps=1)


def _fast_preview():
    api = json.loads((files.WORKFLOWS_DIR / "api" / "genesistex_fast_preview.api.json").read_text())
    prompt = overrides.swap_loaders(api, "sd15")
    return overrides.apply_overrides(prompt, SMALL)


@contextlib.contextmanager
def _cache(host, choice):
    """The host's executors built with ``choice`` for the duration (as if the host had been started so)."""
    saved = host.api
    host.api = dataclasses.replace(saved, cache=choice,
                                   executor_kwargs=host_api.executor_kwargs(host.version, host.execution, choice))
    host._executor = None
    try:
        yield host
    finally:
        host.api = saved
        host._executor = None


def _cache_kinds(host):
    types = getattr(host.execution, "CacheType", None)
    return list(types.__members__) if types is not None else [""]


def test_describe_names_the_version_and_the_cache(plugin_host):
    text = plugin_host.describe()
    assert plugin_host.version in text and plugin_host.api.cache.describe() in text


def test_every_cache_the_host_offers_runs_the_fast_preview(plugin_host, inputs):
    """Each cache type of the host's own CacheType (none on the March 2024 engine) executes the shipped graph and
    writes its GLB; a RAM-pressure cache whose headroom exceeds the machine's RAM drops cached results after every
    node, weighing the GTEX_MESH outputs by their get_ram_usage."""
    for kind in _cache_kinds(plugin_host):
        choice = host_api.CacheChoice(kind, lru=2 if kind == "LRU" else 0, ram=1e6 if kind == "RAM_PRESSURE" else 0)
        with _cache(plugin_host, choice):
            result = plugin_host.run_prompt(_fast_preview())
        glbs = [o["3d"][0] for o in result.outputs.values() if "3d" in o]
        assert glbs and (plugin_host.output_dir / glbs[0]["subfolder"] / glbs[0]["filename"]).is_file(), kind


def test_a_mesh_weighs_what_it_holds(plugin_host, inputs):
    """What v0.3.75's RAM-pressure cache reads of a GTEX_MESH output (``get_ram_usage``; the cache counts tensors
    itself but not the objects that hold them): its tensors, the file's binary chunk, its share of the caches."""
    mesh = gloading.load_mesh(str(inputs / "Duck.glb"))
    tensors = sum(t.element_size() * t.nelement() for t in (mesh.vertices, mesh.faces, mesh.uvs, mesh.texture)
                  if t is not None)
    before = mesh.get_ram_usage()
    assert before >= tensors + len(mesh.source_document.binary)
    from comfyui_genesistex.gtex_core import render as grender
    from comfyui_genesistex.gtex_core.support.owned_cache import tensor_bytes

    geometry = grender.texel_geometry(mesh, 256)  # cached while the mesh lives, owned by it (and any equal mesh)
    share = grender.TEXEL_CACHE.share_of(mesh)
    assert 0 < share <= tensor_bytes(geometry) and mesh.get_ram_usage() == pytest.approx(before + share, abs=1)


def test_cli_cache_options_reach_the_host(plugin_host, tmp_path):
    """``--cache-none`` (v0.3.x) runs; on a host without the option the CLI names it, before anything runs."""
    cmd = [sys.executable, "-m", "comfyui_genesistex", "run", "genesistex_fast_preview", "--comfyui",
           str(plugin_host.comfy_path), "--tiny-models", "--cpu", "--mesh", str(DEMO_MESH), "--view-size",
           "128", "--texture-size", "256", "--steps", "1", "--output", str(tmp_path), "--quiet"]
    has_option = "--cache-none" in (plugin_host.comfy_path / "comfy" / "cli_args.py").read_text()
    proc = subprocess.run([*cmd, "--cache-none"], capture_output=True, text=True, timeout=600)
    if has_option:
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert list(tmp_path.rglob("*.glb"))
    else:
        assert proc.returncode != 0 and "has no --cache-none option" in proc.stderr, proc.stderr[-3000:]
