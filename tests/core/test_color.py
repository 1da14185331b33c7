import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core.refine import color as gcolor


def sorted_cdf_reference(source, reference):
    """Direct numpy sorted-CDF matching of 1-D arrays (distinct values -> cumulative frequencies -> interp)."""
    s_vals, s_idx, s_counts = np.unique(source, return_inverse=True, return_counts=True)
    r_vals, r_counts = np.unique(reference, return_counts=True)
    s_q = np.cumsum(s_counts) / source.size
    r_q = np.cumsum(r_counts) / reference.size
    return np.interp(s_q, r_q, r_vals)[s_idx]


class TestMatchHistograms:
    def test_equals_sorted_cdf_reference(self):
        g = torch.Generator().manual_seed(0)
        src = (torch.rand(1, 16, 16, 3, generator=g) * 255).round() / 255  # ties, like 8-bit images
        ref = torch.rand(1, 20, 10, 3, generator=g) ** 2
        out = gcolor.match_histograms(src, ref)
        for c in range(3):
            expected = sorted_cdf_reference(src[0, ..., c].numpy().ravel().astype(np.float64),
                                            ref[0, ..., c].numpy().ravel().astype(np.float64))
            assert np.allclose(out[0, ..., c].numpy().ravel(), expected, atol=1e-6)

    def test_only_masked_pixels_change(self):
        g = torch.Generator().manual_seed(1)
        src, ref = torch.rand(2, 8, 8, 3, generator=g), torch.rand(2, 8, 8, 3, generator=g) * 0.3
        mask = torch.zeros(2, 8, 8)
        mask[:, 2:6, 2:6] = 1
        out = gcolor.match_histograms(src, ref, mask, None)
        assert torch.equal(out[mask == 0], src[mask == 0])
        assert not torch.allclose(out[mask == 1], src[mask == 1])
        assert float(out[mask == 1].max()) <= 0.3 + 1e-6

    def test_reference_mask_defines_target_histogram(self):
        src = torch.linspace(0, 1, 64).reshape(1, 8, 8, 1)
        ref = torch.zeros(1, 8, 8, 1)
        ref[:, :4] = 0.9  # only these pixels count
        rmask = torch.zeros(1, 8, 8)
        rmask[:, :4] = 1
        out = gcolor.match_histograms(src, ref, None, rmask)
        assert torch.allclose(out, torch.full_like(out, 0.9))

    def test_self_match_is_identity(self):
        img = torch.rand(3, 12, 12, 3, generator=torch.Generator().manual_seed(2))
        assert torch.allclose(gcolor.match_histograms(img, img), img, atol=1e-7)

    def test_constant_and_empty_masks(self):
        const = torch.full((1, 4, 4, 3), 0.25)
        ref = torch.rand(1, 4, 4, 3)
        out = gcolor.match_histograms(const, ref)
        assert torch.isfinite(out).all()
        out2 = gcolor.match_histograms(ref, const)
        assert torch.allclose(out2, const)
        empty = torch.zeros(1, 4, 4)
        assert torch.equal(gcolor.match_histograms(ref, const, empty, None), ref)
        assert torch.equal(gcolor.match_histograms(ref, const, None, empty), ref)

    def test_batch_with_single_reference(self):
        src = torch.rand(4, 6, 6, 3)
        ref = torch.rand(1, 6, 6, 3) * 0.5
        out = gcolor.match_histograms(src, ref)
        assert out.shape == src.shape and float(out.max()) <= 0.5

    def test_lab_space(self):
        src = torch.rand(1, 8, 8, 3, generator=torch.Generator().manual_seed(3))
        ref = torch.rand(1, 8, 8, 3, generator=torch.Generator().manual_seed(4)) * torch.tensor([1.0, 0.5, 0.2])
        out = gcolor.match_histograms(src, ref, space="lab")
        assert out.shape == src.shape and torch.isfinite(out).all()
        # the colour cast moves towards the reference's
        assert abs(float(out[..., 2].mean() - ref[..., 2].mean())) < abs(float(src[..., 2].mean() - ref[..., 2].mean()))

    @pytest.mark.parametrize("kw,msg", [({"space": "hsv"}, "colour space"),
                                        ({"source_mask": torch.ones(1, 3, 3)}, "source_mask must have shape")])
    def test_bad(self, kw, msg):
        with pytest.raises(gcolor.ColorError, match=msg):
            gcolor.match_histograms(torch.rand(1, 4, 4, 3), torch.rand(1, 4, 4, 3), **kw)
