"""GTexStyleConsistency on the host's tiny SD1.5 / SDXL UNets and the tiny VAE."""

from __future__ import annotations

import copy
import math
import sys

import pytest
import torch

from comfyui_genesistex.headless.workflows import Output, PromptBuilder

from . import harness

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host

SCOPE_ALL = "all_views"


@pytest.fixture(scope="module")
def models(plugin_host):
    out = {}
    for arch in ("sd15", "sdxl"):
        r = plugin_host.run_prompt({
            "ckpt": {"class_type": "GTexTestTinyCheckpoint", "inputs": {"seed": 0, "arch": arch}},
            "pos": {"class_type": "CLIPTextEncode", "inputs": {"text": "a cow", "clip": ["ckpt", 1]}},
            "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["pos", 0]}},
        })
        out[arch] = (r.output("ckpt", 0), r.output("ckpt", 2), r.output("pos", 0))
    return out


def node(plugin_host):
    return plugin_host.node_class_mappings["GTexStyleConsistency"]()


def patches_module(plugin_host):
    """The host-loaded ``nodes._style_patches`` (the module the host's GTexStyleConsistency uses)."""
    return harness.plugin_module(plugin_host, "nodes._style_patches")


def patched(plugin_host, model, vae=None, attention=True, group_norm=True, scope=SCOPE_ALL, scope_views=4):
    return node(plugin_host).patch(model, attention, group_norm, scope, scope_views, True, False, vae)


def eps(m, x, cond, cond_or_uncond, t=500.0):
    """The UNet call exactly as the host's calc_cond batch makes it (transformer options, function wrapper)."""
    import comfy.model_management as mm

    mm.load_models_gpu([m])
    emb, opts = cond[0]
    c = {"c_crossattn": emb.expand(x.shape[0], -1, -1).to(x)}
    if opts.get("pooled_output") is not None and getattr(m.model, "adm_channels", 0):
        # SDXL: the host builds y from the pooled text + size embeddings
        y = m.model.encode_adm(pooled_output=opts["pooled_output"], width=64, height=64, crop_w=0, crop_h=0,
                               target_width=64, target_height=64)
        c["y"] = y.expand(x.shape[0], -1).to(x)
    to = copy.copy(m.model_options.get("transformer_options", {}))
    to["cond_or_uncond"] = list(cond_or_uncond)
    c["transformer_options"] = to
    timestep = torch.full((x.shape[0],), float(m.model.model_sampling.sigma(torch.tensor(t))))
    wrapper = m.model_options.get("model_function_wrapper")
    with torch.no_grad():
        if wrapper is not None:
            return wrapper(m.model.apply_model, {"input": x, "timestep": timestep, "c": c,
                                                 "cond_or_uncond": list(cond_or_uncond)})
        return m.model.apply_model(x, timestep, **c)


def latents(n, seed=0, size=16):
    return torch.randn(n, 4, size, size, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("arch", ["sd15", "sdxl"])
class TestUNet:
    def test_single_view_and_disabled_equal_unpatched(self, plugin_host, models, arch):
        model, _, cond = models[arch]
        x = latents(2)
        base = eps(model, x, cond, [1, 0])  # 2 chunks of N = 1 view
        m, _ = patched(plugin_host, model)
        assert torch.equal(eps(m, x, cond, [1, 0]), base)
        off, _ = patched(plugin_host, model, attention=False, group_norm=False)
        x4 = latents(4, 1)
        assert torch.equal(eps(off, x4, cond, [0]), eps(model, x4, cond, [0]))

    def test_cross_view_coupling(self, plugin_host, models, arch):
        model, _, cond = models[arch]
        m, _ = patched(plugin_host, model)
        x = latents(4)
        y = x.clone()
        y[1] += 1.0
        assert not torch.allclose(eps(m, x, cond, [0])[0], eps(m, y, cond, [0])[0], atol=1e-6)
        assert torch.allclose(eps(model, x, cond, [0])[0], eps(model, y, cond, [0])[0], atol=1e-6)
        for flags in ((True, False), (False, True)):  # each change alone couples the views too
            mm_, _ = patched(plugin_host, model, None, *flags)
            assert not torch.allclose(eps(mm_, x, cond, [0])[0], eps(mm_, y, cond, [0])[0], atol=1e-6)

    def test_view_permutation_equivariance(self, plugin_host, models, arch):
        model, _, cond = models[arch]
        m, _ = patched(plugin_host, model)
        x = latents(4, 3)
        perm = torch.tensor([3, 1, 0, 2])
        assert torch.allclose(eps(m, x[perm], cond, [0]), eps(m, x, cond, [0])[perm], atol=1e-4)

    def test_chunks_group_separately(self, plugin_host, models, arch):
        """cond and uncond chunks of N = 4 batched together give what each chunk gives alone."""
        model, _, cond = models[arch]
        m, _ = patched(plugin_host, model)
        x = latents(8, 4)
        together = eps(m, x, cond, [0, 1])
        assert torch.allclose(together[:4], eps(m, x[:4], cond, [0]), atol=1e-4)
        assert torch.allclose(together[4:], eps(m, x[4:], cond, [1]), atol=1e-4)

    def test_group_norm_equals_manual_all_view_norm(self, plugin_host, models, arch):
        model, _, _ = models[arch]
        m, _ = patched(plugin_host, model, attention=False)
        key, twin = next((k, v) for k, v in m.object_patches.items() if isinstance(v, torch.nn.GroupNorm))
        assert getattr(twin, "_gtex_cross_view", False)
        import comfy.utils

        twin._gtex_grouping.views = 4
        try:
            x = torch.randn(8, twin.num_channels, 5, 5)
            with torch.no_grad():
                out = twin(x)
        finally:
            twin._gtex_grouping.views = None
        g = twin.num_groups
        ref = torch.empty_like(x)
        for chunk in range(2):
            xs = x[chunk * 4:(chunk + 1) * 4].reshape(4, g, -1, 5, 5)
            mean = xs.mean(dim=(0, 2, 3, 4), keepdim=True)
            var = xs.var(dim=(0, 2, 3, 4), unbiased=False, keepdim=True)
            ref[chunk * 4:(chunk + 1) * 4] = ((xs - mean) / torch.sqrt(var + twin.eps)).reshape(4, -1, 5, 5)
        ref = ref * twin.weight.detach()[None, :, None, None] + twin.bias.detach()[None, :, None, None]
        assert torch.allclose(out, ref, atol=1e-5)
        # it shares the original's Parameter objects (LoRA / casting / offload see one weight)
        assert twin.weight is comfy.utils.get_attr(model.model, key).weight
        assert isinstance(twin, twin._gtex_base) and not getattr(twin._gtex_base, "_gtex_cross_view", False)

    def test_attention_equals_concatenated_kv_reference(self, plugin_host, models, arch):
        model, _, _ = models[arch]
        mod = patches_module(plugin_host)
        attn = next(m for name, m in model.model.diffusion_model.named_modules() if name.endswith("attn1"))
        patch = mod.make_attn1_patch("all", 4)
        x = torch.randn(8, 6, attn.to_q.in_features)  # 2 chunks x 4 views, 6 tokens
        with torch.no_grad():
            n, ctx, val = patch(x, x, x, {"cond_or_uncond": [0, 1]})
            got = attn(n, context=ctx, value=val)
            heads = attn.heads
            for b in range(8):
                chunk = b // 4
                kv_in = x[chunk * 4:(chunk + 1) * 4].reshape(24, -1)
                q = attn.to_q(x[b]).reshape(6, heads, -1).transpose(0, 1)
                k = attn.to_k(kv_in).reshape(24, heads, -1).transpose(0, 1)
                v = attn.to_v(kv_in).reshape(24, heads, -1).transpose(0, 1)
                a = torch.softmax(q @ k.transpose(1, 2) / math.sqrt(q.shape[-1]), -1) @ v
                ref = attn.to_out(a.transpose(0, 1).reshape(6, -1))
                assert torch.allclose(got[b], ref, atol=1e-4)

    def test_neighbour_scope_runs_and_couples(self, plugin_host, models, arch):
        model, _, cond = models[arch]
        m, _ = patched(plugin_host, model, scope="reference_neighbours", scope_views=3)
        x = latents(6)
        y = x.clone()
        y[0] += 1.0  # the reference view reaches everyone
        out_x, out_y = eps(m, x, cond, [0]), eps(m, y, cond, [0])
        assert not torch.allclose(out_x[3], out_y[3], atol=1e-6)


class TestReversibilityAndComposition:
    def test_upstream_model_unchanged_and_no_double_wrap(self, plugin_host, models):
        model, _, cond = models["sd15"]
        x = latents(4, 7)
        before = eps(model, x, cond, [0])
        m, _ = patched(plugin_host, model)
        eps(m, x, cond, [0])
        assert torch.equal(eps(model, x, cond, [0]), before)
        # no wrapper left in the real module tree
        assert not any(getattr(mod, "_gtex_cross_view", False) for mod in model.model.diffusion_model.modules())
        again, _ = patched(plugin_host, m)
        twins = [v for v in again.object_patches.values() if isinstance(v, torch.nn.GroupNorm)]
        assert twins and all(not getattr(t._gtex_base, "_gtex_cross_view", False) for t in twins)
        assert all(type(t).__mro__[1] is t._gtex_base for t in twins)  # a twin of the original, not of a twin
        ours = [p for p in again.model_options["transformer_options"]["patches"]["attn1_patch"]
                if getattr(p, "gtex_cross_view", False)]
        assert len(ours) == 1
        assert torch.allclose(eps(again, x, cond, [0]), eps(m, x, cond, [0]), atol=1e-6)

    def test_composes_with_other_attn1_patch_and_lora(self, plugin_host, models):
        model, _, cond = models["sd15"]
        x = latents(4, 8)

        def other_pack_patch(n, context, value, extra_options):  # e.g. another pack scaling the values
            return n, context, value * 1.5

        gn_key = next(k for k, mod in model.model.named_modules() if isinstance(mod, torch.nn.GroupNorm))
        lora = {gn_key + ".weight": (torch.full_like(model.model.get_parameter(gn_key + ".weight"), 0.5),)}

        def build(other, with_lora):
            base = model.clone()
            if other:
                base.set_model_attn1_patch(other_pack_patch)
            if with_lora:
                base.add_patches(lora, 1.0)
            return patched(plugin_host, base)[0]

        variants = ((False, False), (True, False), (False, True), (True, True))  # (other patch, LoRA)
        plain, with_other, with_lora, both = (eps(build(o, lo), x, cond, [0]) for o, lo in variants)
        assert not torch.allclose(plain, with_other) and not torch.allclose(plain, with_lora)
        assert not torch.allclose(both, with_other) and not torch.allclose(both, with_lora)
        # and cross-view coupling is still there with both
        m = build(True, True)
        y = x.clone()
        y[2] += 1
        assert not torch.allclose(eps(m, x, cond, [0])[0], eps(m, y, cond, [0])[0], atol=1e-6)
        assert torch.equal(eps(model, x, cond, [0]), eps(model, x, cond, [0]))


class TestVAE:
    def decode(self, vae, z):
        mod = sys.modules[[k for k in sys.modules if k.endswith("nodes._latents")][0]]
        return mod.decode_views(vae, z)

    def test_vae_decoder(self, plugin_host, models):
        model, vae, _ = models["sd15"]
        _, pv = patched(plugin_host, model, vae)
        z = latents(4, 9, size=8)
        base = self.decode(vae, z)
        out = self.decode(pv, z)
        assert out.shape == base.shape == (4, 64, 64, 3)
        assert not torch.allclose(out, base, atol=1e-5)
        # single view: identical to the unpatched decoder
        assert torch.allclose(self.decode(pv, z[:1]), self.decode(vae, z[:1]), atol=1e-6)
        # coupling: view 1's latent changes view 0's decoded image
        z2 = z.clone()
        z2[1] += 1.0
        assert not torch.allclose(self.decode(pv, z2)[0], out[0], atol=1e-6)
        assert torch.allclose(self.decode(vae, z2)[0], base[0], atol=1e-6)
        # the upstream VAE decodes bit-identically after the patched run
        assert torch.equal(self.decode(vae, z), base)
        assert pv.patcher is not vae.patcher and not vae.patcher.object_patches


def test_whole_graph_with_style_consistency(plugin_host, inputs):
    """Style consistency in the sampler graph changes the texture (the patches are live in the real sampling), and
    the upstream model and VAE sample exactly as before afterwards (nothing was patched in place)."""
    from .test_sampler_graph import sampler_prompt

    plain_before = plugin_host.run_prompt(sampler_prompt(plugin_host)).output("gtex", 0)
    p = sampler_prompt(plugin_host)
    g = PromptBuilder.for_nodes(plugin_host.node_class_mappings)
    g.add("style", "GTexStyleConsistency", model=Output("ckpt", 0), vae=Output("ckpt", 2),
          attention_scope=SCOPE_ALL)  # the other widgets at their defaults: attention, group norm, VAE decoder on
    p.update(g.prompt())
    p["gtex"]["inputs"]["model"] = ["style", 0]
    p["gtex"]["inputs"]["vae"] = ["style", 1]
    tex = plugin_host.run_prompt(p).output("gtex", 0)
    assert tex.shape == (1, 128, 128, 3) and torch.isfinite(tex).all()
    assert float((tex - plain_before).abs().mean()) > 1e-3  # the cross-view patches changed the result
    # the same seed without the patch node: bit-identical to the first plain run
    assert torch.equal(plugin_host.run_prompt(sampler_prompt(plugin_host)).output("gtex", 0), plain_before)
