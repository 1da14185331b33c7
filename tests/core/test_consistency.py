import pytest
import torch
import torch.nn.functional as F

from comfyui_genesistex.gtex_core.diffusion import consistency as gc


class TestScope:
    def test_all(self):
        s = gc.scope_indices(4, "all")
        assert s.tolist() == [[0, 1, 2, 3]] * 4

    def test_neighbours(self):
        s = gc.scope_indices(8, "neighbours", 4)
        assert s.shape == (8, 4)
        for i, row in enumerate(s.tolist()):
            assert row[0] == 0 and i in row and len(set(row)) == 4  # reference, itself, distinct
        assert s[3].tolist() == [0, 3, 4, 2]

    def test_neighbours_falls_back_to_all_for_few_views(self):
        assert gc.scope_indices(3, "neighbours", 4).tolist() == [[0, 1, 2]] * 3

    def test_bad(self):
        with pytest.raises(gc.ConsistencyError, match="scope must be one of"):
            gc.scope_indices(4, "ring")
        with pytest.raises(gc.ConsistencyError, match="cannot hold 3 equal"):
            gc.views_per_chunk(8, 3)


class TestGather:
    def test_all_views_concatenated_per_chunk(self):
        x = torch.arange(2 * 3 * 2 * 1, dtype=torch.float32).reshape(6, 2, 1)  # 2 chunks x 3 views, L=2
        out = gc.gather_views(x, 3, gc.scope_indices(3))
        assert out.shape == (6, 6, 1)
        for b in range(6):
            chunk = b // 3
            assert torch.equal(out[b], x[chunk * 3:(chunk + 1) * 3].reshape(6, 1))


class TestGroupNorm:
    def test_equals_manual_all_view_statistics(self):
        torch.manual_seed(0)
        x = torch.randn(8, 6, 5, 4)  # 2 chunks x 4 views, C = 6, 3 groups
        w, b = torch.randn(6), torch.randn(6)
        out = gc.cross_view_group_norm(x, 4, 3, w, b, 1e-5)
        ref = torch.empty_like(x)
        for chunk in range(2):
            xs = x[chunk * 4:(chunk + 1) * 4]
            for g in range(3):
                part = xs[:, 2 * g:2 * g + 2]
                mean, var = part.mean(), part.var(unbiased=False)
                ref[chunk * 4:(chunk + 1) * 4, 2 * g:2 * g + 2] = (part - mean) / torch.sqrt(var + 1e-5)
        ref = ref * w[None, :, None, None] + b[None, :, None, None]
        assert torch.allclose(out, ref, atol=1e-5)

    def test_single_view_is_plain_group_norm(self):
        x = torch.randn(3, 4, 5, 5)
        assert torch.allclose(gc.cross_view_group_norm(x, 1, 2), F.group_norm(x, 2), atol=1e-6)

    def test_view_permutation_equivariance(self):
        x = torch.randn(4, 4, 3, 3)
        perm = torch.tensor([2, 0, 3, 1])
        assert torch.allclose(gc.cross_view_group_norm(x[perm], 4, 2), gc.cross_view_group_norm(x, 4, 2)[perm],
                              atol=1e-6)


class TestJointSpatialAttention:
    def test_every_query_sees_every_view(self):
        def attention(q, k, v):  # plain softmax attention over the H*W tokens of (B, C, H, W)
            b, c, h, w = q.shape
            qq, kk, vv = (t.reshape(b, c, h * w).transpose(1, 2) for t in (q, k, v))
            a = torch.softmax(qq @ kk.transpose(1, 2) / c ** 0.5, dim=-1) @ vv
            return a.transpose(1, 2).reshape(b, c, h, w)

        torch.manual_seed(1)
        q, k, v = (torch.randn(4, 3, 2, 2) for _ in range(3))
        out = gc.joint_spatial_attention(attention, q, k, v, 4)
        # reference: keys/values of all 4 views concatenated for each view's queries
        keys = k.reshape(4, 3, 4).transpose(1, 2).reshape(1, 16, 3)
        vals = v.reshape(4, 3, 4).transpose(1, 2).reshape(1, 16, 3)
        for i in range(4):
            qi = q[i].reshape(3, 4).T
            ref = torch.softmax(qi @ keys[0].T / 3 ** 0.5, -1) @ vals[0]
            assert torch.allclose(out[i].reshape(3, 4).T, ref, atol=1e-5)

    def test_large_maps_run_in_bounded_chunks_with_the_same_result(self):
        """Above the score budget the joint attention runs its own query chunks (never the host's kernel, whose
        slices follow the free memory it sees): same values as the host-kernel path."""
        calls = []

        def attention(q, k, v):
            calls.append(q.shape)
            b, c, h, w = q.shape
            qq, kk, vv = (t.reshape(b, c, h * w).transpose(1, 2) for t in (q, k, v))
            a = torch.softmax(qq @ kk.transpose(1, 2) / c ** 0.5, dim=-1) @ vv
            return a.transpose(1, 2).reshape(b, c, h, w)

        torch.manual_seed(2)
        q, k, v = (torch.randn(8, 5, 4, 3) for _ in range(3))  # 2 groups of 4 views, 48 tokens per group
        whole = gc.joint_spatial_attention(attention, q, k, v, 4)
        assert len(calls) == 1
        chunked = gc.joint_spatial_attention(attention, q, k, v, 4, score_budget=48 * 4 * 2 * 7)  # 7 queries/chunk
        assert len(calls) == 1  # the host kernel was not called again
        assert torch.allclose(chunked, whole, atol=1e-5)


def _sdpa(q, k, v):
    """(B, H, L, D) attention, as the host's kernels compute it."""
    return torch.nn.functional.scaled_dot_product_attention(q, k, v)


class TestJointCrossViewAttention:
    """Image tokens of every view attend to their own text and the image tokens of the views in scope."""

    def _qkv(self, b=4, heads=2, text=3, image=5, dim=8, seed=0):
        g = torch.Generator().manual_seed(seed)
        return [torch.randn((b, heads, text + image, dim), generator=g) for _ in range(3)]

    def test_a_scope_of_itself_is_the_plain_joint_attention(self):
        q, k, v = self._qkv()
        own = torch.arange(2)[:, None]  # each of the 2 views sees only itself
        out = gc.joint_cross_view_attention(_sdpa, q, k, v, 2, 5, own, token_dim=2, out_token_dim=2)
        assert torch.allclose(out, _sdpa(q, k, v), atol=1e-6)

    def test_golden_against_an_explicit_softmax(self):
        q, k, v = self._qkv(b=4, text=3, image=5)  # 2 chunks (cond, uncond) of 2 views
        out = gc.joint_cross_view_attention(_sdpa, q, k, v, 2, 5, gc.scope_indices(2), token_dim=2,
                                               out_token_dim=2)
        for b in range(4):
            chunk = b // 2 * 2
            keys = torch.cat([k[b, :, :3], k[chunk, :, 3:], k[chunk + 1, :, 3:]], dim=1)
            values = torch.cat([v[b, :, :3], v[chunk, :, 3:], v[chunk + 1, :, 3:]], dim=1)
            weights = torch.softmax(q[b, :, 3:] @ keys.transpose(1, 2) / 8 ** 0.5, dim=-1)
            assert torch.allclose(out[b, :, 3:], weights @ values, atol=1e-5), b
            assert torch.allclose(out[b, :, :3], _sdpa(q[b:b + 1], k[b:b + 1], v[b:b + 1])[0, :, :3], atol=1e-6)

    def test_token_layouts_agree(self):
        """(B, L, H D) in and out (SD3's MMDiT) gives what (B, H, L, D) gives (FLUX)."""
        q, k, v = self._qkv()
        scope = gc.scope_indices(2)
        heads_first = gc.joint_cross_view_attention(_sdpa, q, k, v, 2, 5, scope, token_dim=2, out_token_dim=2)

        def flat(t):
            return t.transpose(1, 2).reshape(t.shape[0], t.shape[2], -1)

        def sdpa_flat(qq, kk, vv):
            split = [t.reshape(t.shape[0], t.shape[1], 2, -1).transpose(1, 2) for t in (qq, kk, vv)]
            return flat(_sdpa(*split))

        tokens_first = gc.joint_cross_view_attention(sdpa_flat, flat(q), flat(k), flat(v), 2, 5, scope)
        assert torch.allclose(tokens_first, flat(heads_first), atol=1e-6)

    def test_image_queries_run_in_chunks_within_the_score_budget(self):
        q, k, v = self._qkv(b=4, heads=2, text=3, image=40)
        calls = []

        def counted(qq, kk, vv):
            calls.append(qq.shape[2])
            return _sdpa(qq, kk, vv)

        scope = gc.scope_indices(2)
        whole = gc.joint_cross_view_attention(_sdpa, q, k, v, 2, 40, scope, token_dim=2, out_token_dim=2, heads=2)
        # scores of one image query: 4 batch x 2 heads x 83 keys x 4 bytes; a budget of 10 queries' worth
        budget = 10 * 4 * 2 * 83 * 4
        chunked = gc.joint_cross_view_attention(counted, q, k, v, 2, 40, scope, token_dim=2, out_token_dim=2,
                                                heads=2, score_budget=budget)
        assert calls == [10, 10, 10, 10, 3]  # four image chunks, then the text queries
        assert torch.allclose(chunked, whole, atol=1e-6)

    def test_image_only_attention_and_bad_counts(self):
        q, k, v = self._qkv(text=0, image=6)
        out = gc.joint_cross_view_attention(_sdpa, q, k, v, 2, 6, gc.scope_indices(2), token_dim=2,
                                               out_token_dim=2)
        assert out.shape == q.shape
        with pytest.raises(gc.ConsistencyError, match="7 image tokens in a joint attention of 6"):
            gc.joint_cross_view_attention(_sdpa, q, k, v, 2, 7, gc.scope_indices(2), token_dim=2)
