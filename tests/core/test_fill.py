import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.render import cameras as gcam
from comfyui_genesistex.gtex_core.uv import fill as gfill


@pytest.fixture(scope="module")
def spot(mesh_path):
    return guv.ensure_uvs(gloading.load_mesh(mesh_path("spot.obj")))[0]


def _chart(mesh, size):
    return grender.texel_geometry(mesh, size).mask


class TestFillUnpainted:
    def test_constant_views_bake_and_export_without_black_texels(self, spot, tmp_path):
        size = 256
        cams = gcam.make_camera_set(gcam.PAPER_SAMPLING, 128, 128)
        views = torch.full((len(cams), 128, 128, 3), 0.5)
        texture, coverage = grender.bake_views(spot, cams, views, size)
        chart = _chart(spot, size)
        unpainted = chart & ~coverage
        assert float(unpainted.sum() / chart.sum()) > 0.02  # 4 views leave the underside and folds unseen
        assert bool((texture[unpainted] == 0).all())  # what the bake leaves there
        filled = gfill.fill_unpainted(spot, texture, coverage)
        assert torch.allclose(filled[chart], torch.full_like(filled[chart], 0.5), atol=1e-5)
        assert torch.allclose(filled, torch.full_like(filled, 0.5), atol=1e-5)  # gutters too
        assert torch.equal(filled[coverage], texture[coverage])  # painted texels never change
        result = gexport.export_mesh(spot, filled, str(tmp_path), "fill/spot", ("glb",))
        back = gloading.load_mesh(str(tmp_path / result.relative[0]))
        assert back.texture is not None
        assert float(back.texture[chart].min()) > 0.45  # no chart texel of the GLB is black

    def test_takes_the_colour_of_painted_surface_nearby(self, spot):
        size = 128
        geo = grender.texel_geometry(spot, size)
        chart = geo.mask
        x = geo.position[..., 0]
        texture = torch.zeros(size, size, 3)
        texture[..., 0] = (x > 0).float()  # red on +x, blue on -x
        texture[..., 2] = (x <= 0).float()
        painted = chart & (x.abs() > 0.15)  # a strip around x = 0 unpainted
        filled = gfill.fill_unpainted(spot, texture * painted[..., None], painted, gutters=False)
        strip = chart & ~painted
        right, left = strip & (x > 0.05), strip & (x < -0.05)
        assert float(filled[right][:, 0].mean()) > 0.9 and float(filled[left][:, 2].mean()) > 0.9
        assert torch.equal(filled[~chart], torch.zeros_like(filled[~chart]))  # gutters=False leaves them

    def test_nothing_painted_gives_neutral_grey(self, spot):
        size = 64
        filled = gfill.fill_unpainted(spot, torch.zeros(size, size, 3), torch.zeros(size, size, dtype=torch.bool))
        assert torch.allclose(filled[_chart(spot, size)], torch.full((1, 3), gfill.NEUTRAL))

    def test_any_channel_count_and_batchless_latents(self, spot):
        size = 64
        chart = _chart(spot, size)
        lat = torch.randn(size, size, 4) * chart[..., None]
        filled = gfill.fill_unpainted(spot, lat, chart.clone())
        assert filled.shape == (size, size, 4)
        assert torch.equal(filled[chart], lat[chart])

    def test_mismatched_shapes_name_both(self, spot):
        with pytest.raises(gfill.FillError, match=r"\(64, 64, 3\).*\(32, 32\)"):
            gfill.fill_unpainted(spot, torch.zeros(64, 64, 3), torch.zeros(32, 32, dtype=torch.bool))
