import pytest
import torch
import torch.nn.functional as F

from comfyui_genesistex.gtex_core import consistency as gc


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
