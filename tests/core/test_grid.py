"""Image-grid conventions (gtex_core.grid): golden values, round trips against grid_sample, window filters."""

import torch
import torch.nn.functional as F

from comfyui_genesistex.gtex_core.support import grid as ggrid


class TestCoordinates:
    def test_uv_to_pixels_golden(self):
        uv = torch.tensor([[0.0, 1.0], [1.0, 0.0], [0.25, 0.75]])
        xy = ggrid.uv_to_pixels(uv, 8, 4)
        assert torch.equal(xy, torch.tensor([[0.0, 0.0], [8.0, 4.0], [2.0, 1.0]], dtype=torch.float64))

    def test_uv_grid_samples_the_texel_with_row_0_at_v_1(self):
        tex = torch.arange(16.0).reshape(1, 1, 4, 4)  # value = row * 4 + column
        uv = torch.tensor([[[0.125, 0.875]], [[0.875, 0.125]]])  # centres of texel (0, 0) and (3, 3)
        out = F.grid_sample(tex, ggrid.uv_to_grid(uv).reshape(1, 2, 1, 2), align_corners=False)
        assert out.flatten().tolist() == [0.0, 15.0]

    def test_pixels_to_grid_round_trip_with_uv(self):
        uv = torch.rand(10, 2)
        xy = ggrid.uv_to_pixels(uv, 16, 16)
        g = ggrid.pixels_to_grid(xy, 16, 16)
        assert torch.allclose(g.float(), ggrid.uv_to_grid(uv), atol=1e-6)

    def test_batched_shapes(self):
        assert ggrid.uv_to_grid(torch.rand(2, 3, 5, 2)).shape == (2, 3, 5, 2)
        assert ggrid.pixels_to_grid(torch.rand(7, 4, 2), 8, 8).shape == (7, 4, 2)


class TestFilters:
    def test_erode_removes_the_rim_but_not_at_the_image_border(self):
        m = torch.zeros(8, 8, dtype=torch.bool)
        m[:5, :5] = True  # touches the top-left border
        e = ggrid.erode(m, 1)
        assert e.dtype == torch.bool and e.shape == (8, 8)
        assert bool(e[0, 0]) and bool(e[3, 3]) and not bool(e[4, 4]) and not bool(e[4, 0])
        assert torch.equal(ggrid.erode(m, 0), m)

    def test_erode_batch(self):
        m = torch.ones(3, 6, 6, dtype=torch.bool)
        m[1, 2, 2] = False
        e = ggrid.erode(m, 1)
        assert e.shape == (3, 6, 6) and bool(e[0].all()) and int((~e[1]).sum()) == 9

    def test_min_filter_treats_inf_as_far(self):
        d = torch.full((5, 5), float("inf"))
        d[2, 2] = 0.5
        out = ggrid.min_filter(d, 1)
        assert float(out[1, 1]) == 0.5 and float(out[0, 0]) == 1e9
