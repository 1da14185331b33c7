import pytest
import torch

from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core.refine import epochs as grefine
from comfyui_genesistex.gtex_core.refine import view_batches as gbatch
from comfyui_genesistex.gtex_core.render import cameras as gcam


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gloading.load_mesh(mesh_path("fuze.obj"))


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
    colour of its view, and records the batches (and each request's region)."""

    def __init__(self, half: bool):
        self.half, self.batches, self.regions = half, [], []

    def __call__(self, request):
        return self.paint_batch([request], batch=False)[0]

    def paint_batch(self, requests, batch=True):
        if batch and len({tuple(r.image.shape) for r in requests}) != 1:
            raise AssertionError("a batch of images of different sizes")
        self.batches.append([r.index for r in requests])
        self.regions.append([r.region for r in requests])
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

    def test_inpainting_regions_of_different_sizes_share_a_call_grown_to_one_size(self, fuze):
        """Region canvases of one batch are grown to its largest region: more context around each blank area,
        the same texture as painting the views in turn (a per-pixel model)."""
        size = 128
        front = gcam.make_camera_set([(0, 0)], 128, 128)
        cov = torch.zeros(size, size, dtype=torch.bool)
        texels = grender.texel_geometry(fuze, size)
        painted = gcam.make_camera_set([(0, 0), (0, 180), (45, 90), (-45, 270)], 128, 128)
        for v in grender.render_geometry(fuze, painted):
            cov |= grender.texel_view(texels, v).visible
        start = torch.where(cov[..., None], torch.full((size, size, 3), 0.5), torch.zeros(size, size, 3))
        cams = gcam.make_camera_set([(60, 90), (60, 180), (-30, 225)], 128, 128)
        alone, together = _BatchPainter(False), _BatchPainter(False)
        seq = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], alone, blur_radius=2, layout="region")
        bat = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], together, blur_radius=2, overlap=0.0,
                                    layout="region")
        assert [i for b in together.batches for i in b] == [it.view for it in seq.iterations]
        own = {b[0]: r[0] for b, r in zip(alone.batches, alone.regions)}
        shared = [(b, r) for b, r in zip(together.batches, together.regions) if len(b) > 1]
        assert len(shared) == 1
        views, regions = shared[0]
        assert len({own[i][2:] for i in views}) == 2  # alone, the two regions differ in size
        width, height = (max(own[i][k] for i in views) for k in (2, 3))
        for i, grown in zip(views, regions):
            assert grown[2:] == (width, height)
            x, y, w, h = own[i]  # the grown region holds the view's own
            assert grown[0] <= x and grown[1] <= y and x + w <= grown[0] + width and y + h <= grown[1] + height
            assert grown[0] + width <= 128 and grown[1] + height <= 128
        assert torch.allclose(bat.texture, seq.texture, atol=1e-6)
        assert torch.equal(bat.coverage, seq.coverage)

    def test_img2img_crops_of_a_batch_are_grown_to_one_size(self, fuze):
        size = 128
        tex = torch.rand(size, size, 3, generator=torch.Generator().manual_seed(0))
        cams = gcam.make_camera_set(gcam.PAPER_IMG2IMG, 96, 96)
        alone, together = _BatchPainter(True), _BatchPainter(True)
        seq, seq_views = grefine.img2img_epoch(fuze, cams, tex, alone, crop=True)
        bat, bat_views = grefine.img2img_epoch(fuze, cams, tex, together, overlap=0.0, crop=True)
        assert [i for b in together.batches for i in b] == list(range(len(cams)))
        own = {b[0]: r[0] for b, r in zip(alone.batches, alone.regions)}
        shared = [(b, r) for b, r in zip(together.batches, together.regions) if len(b) > 1]
        assert any(len({own[i][2:] for i in b}) > 1 for b, _ in shared)  # crops of different sizes share a call
        assert all(len({r[2:] for r in regions}) == 1 for _, regions in shared)
        assert torch.allclose(bat, seq, atol=1e-6)
        assert all(v.shape == (96, 96, 3) for v in bat_views)  # whole views back
        for i, (a, b) in enumerate(zip(bat_views, seq_views)):  # the same object (a grown crop shows more sky)
            fg = grender.view_geometry(fuze, cams[i], 96, 96).mask
            assert torch.allclose(a[fg], b[fg], atol=1e-6)


class TestSharedRegions:
    def test_grow_region_keeps_the_region_inside_the_view(self):
        assert grefine.grow_region((40, 40, 32, 32), 64, 48, 128, 128) == (24, 32, 64, 48)  # around its centre
        assert grefine.grow_region((0, 100, 32, 28), 64, 64, 128, 128) == (0, 64, 64, 64)  # held at the edges
        assert grefine.grow_region((96, 0, 32, 32), 128, 32, 128, 128) == (0, 0, 128, 32)
        assert grefine.grow_region((8, 8, 16, 16), 16, 16, 64, 64) == (8, 8, 16, 16)
        with pytest.raises(grefine.RefineError, match="cannot grow a 32x32 region to 16x32"):
            grefine.grow_region((0, 0, 32, 32), 16, 32, 64, 64)
        with pytest.raises(grefine.RefineError, match="inside a 64x64 view"):
            grefine.grow_region((0, 0, 32, 32), 80, 32, 64, 64)

    def test_grown_regions_hold_the_original(self):
        g = torch.Generator().manual_seed(3)
        def pick(lo, hi):  # an int in [lo, hi]
            return int(torch.randint(lo, hi + 1, (1,), generator=g))

        for _ in range(500):
            vw, vh = pick(16, 200), pick(16, 200)
            w, h = pick(1, vw), pick(1, vh)
            x, y = pick(0, vw - w), pick(0, vh - h)
            nw, nh = pick(w, vw), pick(h, vh)
            gx, gy, gw, gh = grefine.grow_region((x, y, w, h), nw, nh, vw, vh)
            assert (gw, gh) == (nw, nh) and 0 <= gx <= x and 0 <= gy <= y
            assert x + w <= gx + gw <= vw and y + h <= gy + gh <= vh

    def test_shared_regions_take_one_kind_under_the_area(self):
        regions = [(0, 0, 64, 64), None, (10, 10, 96, 64), (0, 0, 64, 112), (5, 5, 80, 80)]
        assert grefine.shared_regions(regions, 96 * 80 + 1) == [0, 2, 4]  # 64x112 would make 96 x 112
        assert grefine.shared_regions(regions, 96 * 80) == [0, 2]  # below the area, not at it
        assert grefine.shared_regions(regions, 64 * 64) == [0]
        assert grefine.shared_regions([None, (0, 0, 8, 8), None], 10 ** 6) == [0, 2]
        assert grefine.shared_regions([], 100) == []
        assert grefine.common_size([regions[0], regions[2], regions[4]]) == (96, 80)

    def test_batch_regions_paint_a_mixed_batch_on_the_compact_canvas(self):
        # a compact view in the batch: every view goes on the compact canvas, none waits
        assert grefine.batch_regions([(0, 0, 64, 64), None, (8, 8, 80, 64)], 88 * 88, 128, 128) == ([0, 1, 2],
                                                                                                   [None] * 3)
        # regions only: those under the compact canvas's area, grown to their largest width and height
        kept, regions = grefine.batch_regions([(10, 20, 64, 64), (40, 0, 80, 64), (0, 0, 64, 112)], 88 * 88, 128, 128)
        assert kept == [0, 1] and regions == [(2, 20, 80, 64), (40, 0, 80, 64)]
        assert grefine.batch_regions([(4, 4, 64, 80)], 88 * 88, 128, 128) == ([0], [(4, 4, 64, 80)])
