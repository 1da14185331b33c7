import pytest
import torch

from comfyui_genesistex.gtex_core import cameras as gcam
from comfyui_genesistex.gtex_core import mesh as gmesh
from comfyui_genesistex.gtex_core import refine as grefine
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import view_batches as gbatch


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gmesh.load_mesh(mesh_path("fuze.obj"))


def _mask(size, *cells):
    m = torch.zeros(size, size, dtype=torch.bool)
    for y, x in cells:
        m[y, x] = True
    return m


class TestTexelFootprint:
    def test_holds_every_texel_the_renderer_reads(self, fuze):
        size = 64
        view = grender.view_geometry(fuze, gcam.make_camera_set([(20, 30)], 96, 96)[0], 96, 96)
        probe = torch.zeros((size, size, 1), requires_grad=True)
        grender.render_texture(view, probe, background=0.0).sum().backward()
        read = probe.grad[..., 0] != 0
        footprint = gbatch.texel_footprint(view, size)
        assert bool(read.any()) and not bool((read & ~footprint).any())
        # a superset by the neighbours only: every texel of it touches a texel the renderer reads
        near = torch.nn.functional.max_pool2d(read.float()[None, None], 3, stride=1, padding=1)[0, 0] > 0
        assert not bool((footprint & ~near).any())
        assert int(footprint.sum()) < size * size


class TestGrouping:
    def setup_method(self):
        s = 4
        # view 0 writes (0,0) and reads row 0; view 1 reads/writes row 3 only; view 2 reads (0,0)
        self.access = {
            0: gbatch.TexelAccess(_mask(s, (0, 0), (0, 1)), _mask(s, (0, 0))),
            1: gbatch.TexelAccess(_mask(s, (3, 0), (3, 1)), _mask(s, (3, 1))),
            2: gbatch.TexelAccess(_mask(s, (0, 0), (2, 2)), _mask(s, (2, 2))),
            3: gbatch.TexelAccess(_mask(s, (1, 3)), _mask(s, (1, 3))),
        }

    def test_conflicts_are_what_the_earlier_view_writes_and_the_later_touches(self):
        a = self.access
        assert a[2].conflicts_after(a[0]) == 1  # 0 writes (0,0), 2 reads it
        assert a[0].conflicts_after(a[2]) == 0  # 2 writes (2,2), 0 never touches it
        assert a[1].conflicts_after(a[0]) == 0

    def test_prefix_stops_at_the_first_conflict(self):
        assert gbatch.independent_prefix([0, 1, 2, 3], self.access) == [0, 1]
        assert gbatch.independent_prefix([0, 1, 2, 3], self.access, limit=1) == [0]
        # a tolerance of one texel per written texel lets view 2 in
        assert gbatch.independent_prefix([0, 1, 2, 3], self.access, overlap=1.0) == [0, 1, 2, 3]

    def test_group_skips_a_conflicting_view_and_goes_on(self):
        assert gbatch.independent_group([0, 1, 2, 3], self.access) == [0, 1, 3]
        assert gbatch.independent_group([2, 0, 1], self.access) == [2, 1]  # conflicts count both ways
        assert gbatch.independent_group([], self.access) == []

    def test_bad_settings(self):
        with pytest.raises(gbatch.ViewBatchError, match=r"overlap must be a share in \[0, 1\], got nan"):
            gbatch.independent_group([0], self.access, overlap=float("nan"))
        with pytest.raises(gbatch.ViewBatchError, match="at least one view"):
            gbatch.independent_prefix([0], self.access, limit=0)


class _BatchPainter:
    """A deterministic "model" with the host painter's batch entry point: paints each request's masked area a
    colour of its view, and records the batches."""

    def __init__(self, half: bool):
        self.half, self.batches = half, []

    def __call__(self, request):
        self.batches.append([request.index])
        return self._paint(request)

    def paint_batch(self, requests):
        self.batches.append([r.index for r in requests])
        return [self._paint(r) for r in requests]

    def _paint(self, request):
        colour = torch.tensor([0.1 + 0.2 * (request.index % 4), 0.8, 0.3])
        m = request.mask[..., None].float()
        return request.image * (1 - m) + colour * m if not self.half else request.image * 0.9 + 0.05


class TestBatchedEpochs:
    def test_inpainting_views_that_do_not_interact_paint_together_to_the_same_texture(self, fuze):
        size = 128
        front = gcam.make_camera_set([(0, 0)], 128, 128)
        cov = torch.zeros(size, size, dtype=torch.bool)
        texels = grender.texel_geometry(fuze, size)
        for v in grender.render_geometry(fuze, front):
            cov |= grender.texel_view(texels, v).visible
        start = torch.where(cov[..., None], torch.full((size, size, 3), 0.5), torch.zeros(size, size, 3))
        cams = gcam.make_camera_set([(0, 90), (0, 270), (0, 180), (60, 0)], 128, 128)
        alone, together = _BatchPainter(False), _BatchPainter(False)
        seq = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], alone, blur_radius=2)
        bat = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], together, blur_radius=2, overlap=0.0)
        assert all(len(b) == 1 for b in alone.batches)
        assert max(len(b) for b in together.batches) >= 2 and len(together.batches) < len(alone.batches)
        # here the sequential epoch paints the views in the batches' order, and every view of a batch reads and
        # writes nothing the views before it write: the same texture
        assert [i for b in together.batches for i in b] == [it.view for it in seq.iterations]
        assert torch.allclose(bat.texture, seq.texture, atol=1e-6)
        assert torch.equal(bat.coverage, seq.coverage)
        batch_of = {i: len(b) for b in together.batches for i in b}
        assert [it.batch for it in bat.iterations] == [batch_of[it.view] for it in bat.iterations]

    def test_img2img_batches_consecutive_independent_views_exactly(self, fuze):
        size = 128
        tex = torch.rand(size, size, 3, generator=torch.Generator().manual_seed(0))
        cams = gcam.make_camera_set(gcam.PAPER_IMG2IMG, 96, 96)
        alone, together = _BatchPainter(True), _BatchPainter(True)
        seq, seq_views = grefine.img2img_epoch(fuze, cams, tex, alone)
        bat, bat_views = grefine.img2img_epoch(fuze, cams, tex, together, overlap=0.0)
        assert [i for b in together.batches for i in b] == list(range(len(cams)))  # the cameras' order
        assert len(together.batches) < len(cams)  # some neighbours do not interact
        assert torch.allclose(bat, seq, atol=1e-6)
        assert all(torch.allclose(a, b, atol=1e-6) for a, b in zip(bat_views, seq_views))
