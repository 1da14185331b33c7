"""OwnedCache: bounded by bytes, entries released with the objects they were computed for."""

from __future__ import annotations

import gc

import torch

from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.support.owned_cache import OwnedCache, tensor_bytes


class Owner:
    """Stands in for a node output (a GTexMesh) that the host's cache holds."""


def test_tensor_bytes_counts_nested_tensors():
    geo = grender.TexelGeometry(4, torch.zeros(4, 4, dtype=torch.bool), torch.zeros(4, 4, 3), torch.zeros(4, 4, 3),
                                torch.zeros(5, dtype=torch.int64))
    assert tensor_bytes(geo) == 16 + 2 * 16 * 3 * 4 + 5 * 8
    assert tensor_bytes((torch.zeros(3), [torch.zeros(2, dtype=torch.float64)])) == 12 + 16


def test_hit_and_miss():
    cache, owner = OwnedCache("t", 1000), Owner()
    assert cache.get("a", owner) is None
    value = torch.zeros(10)
    assert cache.put("a", value, owner) is value
    assert cache.get("a", owner) is value and len(cache) == 1 and cache.nbytes == 40


def test_bounded_by_bytes_least_recently_used_goes_first():
    cache, owner = OwnedCache("t", 100), Owner()
    for key in "abc":
        cache.put(key, torch.zeros(10), owner)  # 40 bytes each: c pushes a out
    assert cache.get("a", owner) is None and cache.nbytes == 80
    cache.get("b", owner)  # b is now the most recent: d pushes c out
    cache.put("d", torch.zeros(10), owner)
    assert cache.get("c", owner) is None and cache.get("b", owner) is not None


def test_a_value_larger_than_the_budget_is_returned_not_kept():
    cache, owner = OwnedCache("t", 100), Owner()
    cache.put("small", torch.zeros(10), owner)
    big = torch.zeros(1000)
    assert cache.put("big", big, owner) is big
    assert cache.get("big", owner) is None and cache.get("small", owner) is not None


def test_an_entry_goes_when_its_last_owner_goes():
    cache, a, b = OwnedCache("t", 1000), Owner(), Owner()
    cache.put("k", torch.zeros(10), a)
    cache.get("k", b)  # b uses the same entry (same geometry, another mesh object)
    del a
    gc.collect()
    assert len(cache) == 1
    del b
    gc.collect()
    assert len(cache) == 0 and cache.nbytes == 0


def test_an_owner_dying_inside_a_locked_section_is_released_on_the_way_out():
    cache, owner = OwnedCache("t", 1000), Owner()
    cache.put("k", torch.zeros(10), owner)
    with cache._lock:  # a finalizer can run during any allocation, also while this thread holds the lock
        del owner
        gc.collect()
        assert len(cache._entries) == 1
    assert len(cache) == 0


def test_geometry_caches_follow_the_mesh(mesh_path):
    """The texel geometry and the unwrap of a mesh leave the caches when the mesh object is dropped."""
    from comfyui_genesistex.gtex_core import loading as gloading

    grender.TEXEL_CACHE.clear()
    guv.UNWRAP_CACHE.clear()
    mesh = gloading.load_mesh(mesh_path("fuze.obj"))
    unwrapped = guv.xatlas_unwrap(mesh, guv.UnwrapOptions(128))
    grender.texel_geometry(unwrapped, 64)
    assert grender.texel_geometry(unwrapped, 64) is grender.texel_geometry(unwrapped, 64)  # a hit
    assert len(guv.UNWRAP_CACHE) == 1 and len(grender.TEXEL_CACHE) == 1
    del mesh, unwrapped
    gc.collect()
    assert len(guv.UNWRAP_CACHE) == 0 and len(grender.TEXEL_CACHE) == 0
