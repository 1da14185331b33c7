"""Decoding the N views: the host is asked for the memory, out-of-memory falls back correctly, and a decode that
cannot fit the device at all is refused before sampling with the numbers and the settings to change."""

from __future__ import annotations

import types

import pytest
import torch

from .test_style_consistency import latents, patched


@pytest.fixture(scope="module")
def tiny_vae(plugin_host):
    tiny = plugin_host.node_class_mappings["GTexTestTinyCheckpoint"]
    model, _, vae = tiny().load(0, "sd15")
    return model, vae


@pytest.fixture
def models_mod(plugin_host):
    from comfyui_genesistex.nodes import _latents

    return _latents


class _OOMOnce:
    """Wraps a first-stage model's ``decode``: the first call raises the CUDA out-of-memory error."""

    def __init__(self, decode):
        self.decode, self.calls = decode, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == 1:
            raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 18.00 GiB (injected by the test)")
        return self.decode(*args, **kwargs)


def test_decode_asks_the_host_for_its_memory(tiny_vae, models_mod, monkeypatch):
    import comfy.model_management as mm

    _, vae = tiny_vae
    asked = []
    real = mm.load_models_gpu

    def recording(models, memory_required=0, *args, **kwargs):
        asked.append((list(models), memory_required))
        return real(models, memory_required, *args, **kwargs)

    monkeypatch.setattr(mm, "load_models_gpu", recording)
    z = latents(4, 1, size=8)
    out = models_mod.decode_views(vae, z)
    assert out.shape == (4, 64, 64, 3)
    (models, need), = asked
    assert models == [vae.patcher]
    assert need == 4 * vae.memory_used_decode((1, 4, 8, 8), vae.vae_dtype) > 0


def test_oom_with_a_plain_vae_uses_the_hosts_sliced_decode(tiny_vae, models_mod, monkeypatch):
    _, vae = tiny_vae
    z = latents(3, 2, size=8)
    expected = models_mod.decode_views(vae, z)
    oom = _OOMOnce(vae.first_stage_model.decode)
    monkeypatch.setattr(vae.first_stage_model, "decode", oom)
    host_decode = []
    real = vae.decode
    monkeypatch.setattr(vae, "decode", lambda samples, *a, **k: host_decode.append(samples.shape) or real(samples))
    out = models_mod.decode_views(vae, z)
    assert host_decode == [z.shape] and oom.calls >= 2
    assert out.shape == expected.shape and torch.allclose(out, expected, atol=1e-5)


def test_oom_with_a_cross_view_vae_keeps_the_statistics(plugin_host, tiny_vae, models_mod, monkeypatch):
    model, vae = tiny_vae
    _, pv = patched(plugin_host, model, vae)
    assert models_mod.is_cross_view_vae(pv) and not models_mod.is_cross_view_vae(vae)
    z = latents(4, 3, size=8)
    expected = models_mod.decode_views(pv, z)
    plain = models_mod.decode_views(vae, z)
    assert not torch.allclose(expected, plain, atol=1e-5)  # the cross-view decode really differs
    oom = _OOMOnce(pv.first_stage_model.decode)
    monkeypatch.setattr(pv.first_stage_model, "decode", oom)
    monkeypatch.setattr(pv, "decode", lambda *a, **k: pytest.fail("a cross-view VAE must not be decoded in slices"))
    out = models_mod.decode_views(pv, z)
    assert oom.calls == 2
    assert torch.allclose(out, expected, atol=1e-5)
    monkeypatch.undo()
    # the fallback removed its patches again: the upstream VAE still decodes bit-identically
    assert torch.equal(models_mod.decode_views(vae, z), plain)


def _fake_vae(cross_view, dtype=torch.bfloat16):
    def per_image(shape, dt):  # the host's estimate for SD VAEs, in bf16
        return 2178 * shape[2] * shape[3] * 64 * 2

    return types.SimpleNamespace(gtex_cross_view=cross_view, device=torch.device("cuda", 0), vae_dtype=dtype,
                                 memory_used_decode=per_image)


def test_a_decode_that_cannot_fit_is_refused_up_front(models_mod, monkeypatch):
    import comfy.model_management as mm

    monkeypatch.setattr(mm, "get_total_memory", lambda dev=None, *a, **k: 16 * 2**30)
    shape = (4, 4, 128, 128)  # SDXL: 4 views at 1024^2, 18.3e9 bytes (17.0 GiB) by the host's estimate
    with pytest.raises(models_mod.ModelCompatibilityError) as err:
        models_mod.check_decode_fits(_fake_vae(True), shape, "GTexTextureSpaceSampler")
    msg = str(err.value)
    assert "17.0 GB" in msg and "16.0 GB" in msg and "1024x1024" in msg
    assert "view_size" in msg and "--fp16-vae" in msg and "vae_decoder" in msg
    models_mod.check_decode_fits(_fake_vae(False), shape, "x")  # a plain VAE decodes in slices: no refusal
    models_mod.check_decode_fits(_fake_vae(True), (2, 4, 128, 128), "x")  # 9 GB fits


def test_the_sampler_refuses_before_sampling(plugin_host, inputs, monkeypatch):
    """The check runs in the node before any model call (the injected sampler would fail the test)."""
    import comfy.sample

    from . import harness
    from .test_sampler_graph import sampler_prompt

    models_mod = harness.plugin_module(plugin_host, "nodes._latents")  # the module the host's nodes use

    calls = []
    monkeypatch.setattr(models_mod, "check_decode_fits",
                        lambda vae, shape, node: calls.append(shape) or (_ for _ in ()).throw(
                            models_mod.ModelCompatibilityError(f"{node}: too big {shape}")))
    monkeypatch.setattr(comfy.sample, "sample_custom", lambda *a, **k: pytest.fail("sampling started"))
    r = plugin_host.run_prompt(sampler_prompt(plugin_host), check=False)
    assert "too big (4, 4, 16, 16)" in r.error_summary() and calls


def test_bounded_attention_vae_matches_the_host_kernel(plugin_host, tiny_vae, models_mod, monkeypatch):
    """The refiners' and the sampler's VAE copy keeps attention scores within the budget (query chunks above it)
    and decodes/encodes the same images; the upstream VAE is untouched."""
    from comfyui_genesistex.gtex_core.diffusion import consistency as gcons
    from comfyui_genesistex.nodes._style_patches import bounded_attention_vae

    _, vae = tiny_vae
    if not any(n.endswith("mid.attn_1") for n, _ in vae.first_stage_model.named_modules()):
        pytest.skip("this VAE has no mid-block attention")
    z = latents(2, 5, size=8)
    image = torch.rand(1, 64, 64, 3, generator=torch.Generator().manual_seed(0))
    def encode(v):  # the host's encode samples the latent distribution: same RNG state for both
        torch.manual_seed(7)
        return v.encode(image)

    plain_dec, plain_enc = models_mod.decode_views(vae, z), encode(vae)
    bounded = bounded_attention_vae(vae)
    assert bounded is not vae and bounded_attention_vae(bounded) is bounded
    assert not vae.patcher.object_patches and len(bounded.patcher.object_patches) == 2  # encoder + decoder
    monkeypatch.setattr(gcons, "JOINT_ATTENTION_SCORE_BUDGET", 64 * 4 * 5)  # 5 queries per chunk
    calls = []
    real = torch.nn.functional.scaled_dot_product_attention
    monkeypatch.setattr(torch.nn.functional, "scaled_dot_product_attention",
                        lambda *a, **k: calls.append(a[0].shape) or real(*a, **k))
    dec, enc = models_mod.decode_views(bounded, z), encode(bounded)
    assert calls and max(s[2] for s in calls) <= 5
    assert torch.allclose(dec, plain_dec, atol=1e-4) and torch.allclose(enc, plain_enc, atol=1e-4)
    # a cross-view VAE keeps its own (already bounded) decoder kernel
    model, _ = tiny_vae
    _, pv = patched(plugin_host, model, vae)
    bpv = bounded_attention_vae(pv)
    key = next(k for k in bpv.patcher.object_patches if k.startswith("decoder.mid.attn_1"))
    assert bpv.patcher.object_patches[key] is pv.patcher.object_patches[key]
    # with the cross-view copy loaded, its kernels are live on the shared modules: a new bounded copy of the plain
    # VAE must still patch both of its own (it once took the live joint kernel for its own and skipped it)
    models_mod.decode_views(bpv, latents(4, 6, size=8))
    again = bounded_attention_vae(vae)
    assert sorted(again.patcher.object_patches) == sorted(bounded.patcher.object_patches)
    assert all(getattr(f, "gtex_kernel", None) is not None and getattr(f.gtex_kernel, "gtex_kernel", None) is None
               for f in again.patcher.object_patches.values())
