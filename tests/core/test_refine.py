import pytest
import torch
import trimesh

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.refine import epochs as grefine
from comfyui_genesistex.gtex_core.refine import stages as gstages
from comfyui_genesistex.gtex_core.render import cameras as gcam


@pytest.fixture(scope="module")
def fuze(mesh_path):
    return gloading.load_mesh(mesh_path("fuze.obj"))


def coverage_from(mesh, cams, size):
    texels = grender.texel_geometry(mesh, size)
    cov = torch.zeros(size, size, dtype=torch.bool)
    for v in grender.render_geometry(mesh, cams):
        cov |= grender.texel_view(texels, v).visible
    return cov


class TestInpaintEpoch:
    def test_oracle_fills_every_visible_texel_and_keeps_painted_ones(self, fuze):
        size = 256
        tex = torch.nn.functional.interpolate(fuze.texture.permute(2, 0, 1)[None], size=size, mode="area")[0]
        tex = tex.permute(1, 2, 0).contiguous()
        front = gcam.make_camera_set([(0, 0)], 128, 128)
        cov = coverage_from(fuze, front, size)
        start = torch.where(cov[..., None], tex, torch.zeros_like(tex))
        start_copy = start.clone()
        cams = gcam.make_camera_set(gcam.PAPER_INPAINTING, 128, 128)
        target = torch.tensor([0.2, 0.7, 0.4])
        seen = []

        def oracle(request):
            seen.append((request.image.clone(), request.mask.clone(), request.hint.clone()))
            assert request.camera is cams[request.index] and request.reference is front[0]
            out = request.image.clone()
            out[:, 128:] = target  # paints the right half a known colour; the reference half is kept
            return out

        outcome = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], oracle, blur_radius=4,
                                        match_colours=False)
        out, new_cov, its = outcome.texture, outcome.coverage, outcome.iterations
        # painted texels: those under some iteration's blurred mask blend towards the new paint, the rest never
        # change (bit for bit)
        texels = grender.texel_geometry(fuze, size)
        reach = torch.zeros(size, size)
        for it in its:
            tv = grender.texel_view(texels, grender.view_geometry(fuze, cams[it.view], 128, 128))
            soft = grender.inverse_render(it.mask[:, 128:, None].float(), tv)[..., 0] * tv.visible
            reach = torch.maximum(reach, soft)
        far, near = cov & (reach == 0), cov & (reach > 0.2)
        assert int(far.sum()) > 0 and int(near.sum()) > 0
        assert torch.equal(out[far], start[far])
        moved = (out[near] - start[near]).abs().amax(-1) > 1e-4
        assert float(moved.float().mean()) > 0.9  # partly blended...
        towards = (out[near] - target).abs().sum(-1) <= (start[near] - target).abs().sum(-1) + 1e-6
        assert bool(towards.all())  # ...towards the new paint
        fresh = new_cov & ~cov
        assert int(fresh.sum()) > 0
        assert torch.allclose(out[fresh], target.expand(int(fresh.sum()), 3), atol=1e-5)
        assert torch.equal(start, start_copy) and not torch.equal(start, out)  # the input texture is untouched
        visible_any = coverage_from(fuze, cams, size)
        missed = visible_any & ~new_cov
        assert int(missed.sum()) <= 0.002 * int(visible_any.sum())  # bilinear slivers at chart borders at most
        # reference layout: left half = the reference camera's rendering of the current texture, mask 0, its hint
        ref_view = grender.view_geometry(fuze, front[0], 128, 128)
        image0, mask0, hint0 = seen[0]
        assert image0.shape == (128, 256, 3) and mask0.shape == (128, 256) and hint0.shape == (128, 256)
        assert torch.allclose(image0[:, :128], grender.render_texture(ref_view, start, 1.0))
        assert float(mask0[:, :128].abs().max()) == 0.0 and float(mask0[:, 128:].max()) == 1.0
        assert torch.allclose(hint0[:, :128], grender.depth_hint(ref_view))
        assert len(its) <= len(cams)

    def test_view_order_follows_largest_blank_area(self):
        box = trimesh.creation.box(extents=(2.0, 1.0, 1.0))  # +/-Z faces are twice the +/-X faces
        m = guv.xatlas_unwrap(gmesh.mesh_from_arrays(box.vertices, box.faces), guv.UnwrapOptions(texture_size=128))
        cams = gcam.make_camera_set([(0, 0), (0, 90), (0, 180)], 96, 96, projection="orthographic")
        cov = coverage_from(m, cams.subset([0]), 128)
        tex = torch.where(cov[..., None], torch.ones(128, 128, 3), torch.zeros(128, 128, 3))
        its = grefine.inpaint_epoch(m, cams, tex, cov, cams[0], lambda r: r.image, blur_radius=0).iterations
        assert [it.view for it in its] == [2, 1]  # back (largest blank), side; the front has none: early stop
        assert its[0].blank_pixels > its[1].blank_pixels

    def test_min_blank_skips_views_that_paint_little_and_counts_what_the_fill_gets(self, fuze):
        size = 128
        front = gcam.make_camera_set([(0, 0)], 128, 128)
        cov = coverage_from(fuze, front, size)
        start = torch.where(cov[..., None], torch.full((size, size, 3), 0.5), torch.zeros(size, size, 3))
        cams = gcam.make_camera_set([(0, 180), (0, 90), (0, 20)], 128, 128)
        everything = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], lambda r: r.image, blur_radius=2)
        its = everything.iterations
        assert everything.skipped == [] and everything.texels_left == 0
        assert len(its) >= 2
        # a threshold between the two largest blank shares at the start: only the largest is painted
        shares = {}
        for i, cam in enumerate(cams):
            view = grender.view_geometry(fuze, cam, 128, 128)
            seen = grender.instance_texel_view(fuze, size, view).visible
            shares[i] = int(grefine.blank_pixels(view, cov, seen).sum()) / int(view.mask.sum())
        top, second = sorted(shares, key=shares.get, reverse=True)[:2]
        threshold = (shares[top] + shares[second]) / 2
        calls = []

        def paint(request):
            calls.append(request.index)
            out = request.image.clone()
            out[:, out.shape[1] // 2:] = torch.tensor([0.9, 0.1, 0.3])
            return out

        fewer = grefine.inpaint_epoch(fuze, cams, start, cov, front[0], paint, blur_radius=2, min_blank=threshold)
        assert calls == [top]  # only the view with the large blank area costs a diffusion
        assert {s.view for s in fewer.skipped} == {i for i in shares if 0 < shares[i] < threshold}
        assert all(0 < s.blank_share < threshold for s in fewer.skipped)
        # what the skipped views would have painted is still blank, and counted
        assert fewer.texels_left == int((everything.coverage & ~fewer.coverage).sum()) > 0
        # the stage's fill colours it: no chart texel is left black
        done = gstages.inpaint(fuze, cams, start, cov, front[0], paint, blur_radius=2, min_blank=threshold)
        chart = grender.texel_geometry(fuze, size).mask
        assert not bool(((done.texture.amax(-1) == 0) & chart).any())
        with pytest.raises(grefine.RefineError, match="min_blank must be a share of the view in"):
            grefine.inpaint_epoch(fuze, cams, start, cov, front[0], paint, min_blank=1.5)

    def test_compact_canvas_has_the_views_area_and_paints_back_at_full_size(self, fuze):
        size = 128
        front = gcam.make_camera_set([(0, 0)], 128, 128)
        cov = coverage_from(fuze, front, size)
        start = torch.where(cov[..., None], torch.full((size, size, 3), 0.5), torch.zeros(size, size, 3))
        cams = gcam.make_camera_set([(0, 180), (0, 90)], 128, 128)
        target = torch.tensor([0.9, 0.1, 0.3])
        shapes = []

        def paint(request):
            shapes.append((tuple(request.image.shape), tuple(request.mask.shape), tuple(request.hint.shape)))
            half = request.image.shape[1] // 2
            assert float(request.mask[:, :half].abs().max()) == 0.0  # nothing of the mask bleeds into the reference
            out = request.image.clone()
            out[:, half:] = target
            return out

        outs = {layout: grefine.inpaint_epoch(fuze, cams, start, cov, front[0], paint, blur_radius=2,
                                              match_colours=False, layout=layout) for layout in ("paper", "compact")}
        assert shapes[0] == ((128, 256, 3), (128, 256), (128, 256))
        assert shapes[-1] == ((88, 176, 3), (88, 176), (88, 176))  # 128 / sqrt(2) = 90.5 -> 88 (latent grid)
        assert 0.9 < 88 * 176 / (128 * 128) < 1.0
        for out, new_cov in ((o.texture, o.coverage) for o in outs.values()):
            fresh = new_cov & ~cov
            assert int(fresh.sum()) > 0
            assert torch.allclose(out[fresh], target.expand(int(fresh.sum()), 3), atol=1e-4)
        # both layouts paint the same texels
        assert torch.equal(outs["paper"].coverage, outs["compact"].coverage)

    def test_region_canvas_paints_the_blank_part_at_the_views_resolution(self, fuze):
        """A view with a small blank area is painted on [reference | its region]: fewer pixels than the compact
        canvas, at the view's own resolution, and the same texels as on the paper's canvas."""
        size = 128
        front = gcam.make_camera_set([(0, 0), (0, 90), (0, 180), (0, 270)], 128, 128)
        cov = coverage_from(fuze, front, size)
        start = torch.where(cov[..., None], torch.full((size, size, 3), 0.5), torch.zeros(size, size, 3))
        cams = gcam.make_camera_set([(0, 45), (0, 135)], 128, 128)  # between the painted views: thin slivers
        target = torch.tensor([0.9, 0.1, 0.3])
        requests = []

        def paint(request):
            requests.append(request)
            out = request.image.clone()
            out[:, request.image.shape[1] // 2:] = target
            return out

        outs = {layout: grefine.inpaint_epoch(fuze, cams, start, cov, front[0], paint, blur_radius=2,
                                              match_colours=False, layout=layout) for layout in ("paper", "region")}
        regions = [r for r in requests if r.region is not None]
        assert regions, "no view had a small enough blank area"
        assert any(r.region[2] != r.region[3] for r in regions)  # a non-square one: the fitted reference below
        cw, ch = grefine.canvas_half_size(128, 128, "compact")
        for r in regions:
            x, y, w, h = r.region
            assert r.image.shape == (h, 2 * w, 3) and r.mask.shape == r.hint.shape == (h, 2 * w)
            assert w % 8 == 0 and h % 8 == 0 and w >= 64 and h >= 64 and w * h < cw * ch
            assert 0 <= x <= 128 - w and 0 <= y <= 128 - h
            assert float(r.mask[:, :w].abs().max()) == 0.0  # the reference half is kept
            # the whole reference fitted with its aspect kept (128² into w x h): white where it does not reach
            if w != h:
                side = min(w, h)
                gap = (max(w, h) - side) // 2
                ref_half = r.image[:, :w]
                margin = ref_half[:, :gap] if w > h else ref_half[:gap]
                assert gap > 0 and bool((margin == 1.0).all())
        # the same texels painted, with the model's colour
        assert torch.equal(outs["paper"].coverage, outs["region"].coverage)
        fresh = outs["region"].coverage & ~cov
        assert torch.allclose(outs["region"].texture[fresh], target.expand(int(fresh.sum()), 3), atol=1e-4)
        it = outs["region"].iterations[-1]
        assert it.painted_view.shape == (128, 128, 3)

    def test_canvas_sizes(self):
        assert grefine.canvas_half_size(512, 512, "paper") == (512, 512)
        assert grefine.canvas_half_size(512, 512, "compact") == (360, 360)  # 2 x 360² = 0.99 x 512²
        assert grefine.canvas_half_size(1024, 1024, "compact") == (720, 720)
        assert grefine.canvas_half_size(8, 8, "compact") == (8, 8)
        with pytest.raises(grefine.RefineError, match="unknown canvas layout 'wide'"):
            grefine.canvas_half_size(512, 512, "wide")

    def test_bad_inputs(self, fuze):
        cams = gcam.make_camera_set([(0, 0)], 64, 64)
        with pytest.raises(grefine.RefineError, match="coverage mask is"):
            grefine.inpaint_epoch(fuze, cams, torch.zeros(64, 64, 3), torch.zeros(32, 32), cams[0], None)
        with pytest.raises(grefine.RefineError, match="must be square"):
            grefine.inpaint_epoch(fuze, cams, torch.zeros(64, 32, 3), torch.zeros(64, 32), cams[0], None)
        empty = gcam.CameraSet((), 64, 64)
        with pytest.raises(grefine.RefineError, match="empty"):
            grefine.inpaint_epoch(fuze, empty, torch.zeros(64, 64, 3), torch.zeros(64, 64), cams[0], None)


class TestMatchPatchColour:
    def test_drift_measured_on_the_ring_is_taken_off_the_patch(self):
        image = torch.full((32, 32, 3), 0.5)
        blank = torch.zeros(32, 32, dtype=torch.bool)
        blank[8:24, 8:24] = True
        mask = grefine.blur_mask(blank, 4)
        result = torch.where(blank[..., None], torch.tensor([0.3, 0.6, 0.2]), image) + torch.tensor([0.1, -0.05,
                                                                                                      0.0])
        fixed = grefine.match_patch_colour(result, image, mask, blank)
        assert torch.allclose(fixed[blank], torch.tensor([0.3, 0.6, 0.2]).expand(int(blank.sum()), 3), atol=1e-5)
        outside = mask == 0
        assert torch.equal(fixed[outside], result[outside].clamp(0, 1))  # the mask's falloff: 0 outside

    def test_too_small_a_ring_changes_nothing(self):
        image = torch.rand(8, 8, 3)
        mask = torch.zeros(8, 8)
        mask[4, 4] = 0.5
        result = torch.rand(8, 8, 3)
        assert torch.equal(grefine.match_patch_colour(result, image, mask, torch.zeros(8, 8, dtype=torch.bool)),
                           result)


class TestImg2ImgEpoch:
    def test_identity_model_leaves_texture_unchanged(self, fuze):
        size = 256
        tex = torch.nn.functional.interpolate(fuze.texture.permute(2, 0, 1)[None], size=size, mode="area")[0]
        tex = tex.permute(1, 2, 0).contiguous()
        cams = gcam.make_camera_set(gcam.PAPER_IMG2IMG, 256, 256)
        out, views = grefine.img2img_epoch(fuze, cams, tex, lambda r: r.image)
        assert len(views) == 8
        charts = grender.texel_geometry(fuze, size).mask
        err = (out - tex).abs()[charts]
        # measured: mean 0.006, 99th percentile 0.056, max 0.24 at chart borders (R^-1 o R resampling of a photo
        # texture at 256², compounded over 8 views)
        assert float(err.mean()) < 0.01
        assert float(err.quantile(0.99)) < 0.07

    def test_equation_9_hand_case(self):
        tex = torch.tensor([[[1.0], [1.0]], [[0.0], [0.5]]])
        baked = torch.tensor([[[0.0], [3.0]], [[1.0], [0.5]]])
        w = torch.tensor([[0.25, 1.0], [0.0, 0.5]])
        out = grefine.similarity_update(tex, baked, w)
        assert torch.allclose(out[..., 0], torch.tensor([[0.75, 3.0], [0.0, 0.5]]))

    def test_histogram_matching_removes_colour_drift(self, fuze):
        size = 128
        tex = torch.full((size, size, 3), 0.5)
        cams = gcam.make_camera_set([(0, 0)], 128, 128)

        def drifting_vae(request):  # D(E(x)) with a colour cast
            return (request.image * torch.tensor([1.2, 0.9, 0.8])).clamp(0, 1)

        matched, _ = grefine.img2img_epoch(fuze, cams, tex, drifting_vae, histogram_matching=True)
        raw, _ = grefine.img2img_epoch(fuze, cams, tex, drifting_vae, histogram_matching=False)
        assert float((matched - tex).abs().max()) < 1e-5
        assert float((raw - tex).abs().max()) > 0.05

    def test_each_request_names_its_view(self, fuze):
        cams = gcam.make_camera_set([(0, 0), (0, 90), (0, 180)], 64, 64)
        requests = []

        def model(request):
            requests.append(request)
            return request.image

        grefine.img2img_epoch(fuze, cams, torch.full((64, 64, 3), 0.5), model)
        assert [r.index for r in requests] == [0, 1, 2]
        for r in requests:
            assert r.camera is cams[r.index] and r.reference is None
            assert r.image.shape == (64, 64, 3) and r.mask.shape == r.hint.shape == (64, 64)
            assert r.mask.dtype == torch.bool and bool(r.mask.any())

    def test_bad_model_output(self, fuze):
        cams = gcam.make_camera_set([(0, 0)], 64, 64)
        with pytest.raises(grefine.RefineError, match="returned"):
            grefine.img2img_epoch(fuze, cams, torch.zeros(64, 64, 3), lambda r: r.image[:32])

    def test_cropped_views_repaint_the_object_only_and_give_the_same_texture(self, fuze):
        """With ``crop`` the model sees the part of each view around the object at the view's resolution; a
        model that works pixel by pixel gives the same texture and whole views."""
        size = 128
        tex = torch.nn.functional.interpolate(fuze.texture.permute(2, 0, 1)[None], size=size, mode="area")[0]
        tex = tex.permute(1, 2, 0).contiguous()
        cams = gcam.make_camera_set([(0, 0), (0, 90), (30, 180)], 128, 128)
        seen = []

        def model(request):  # a colour change per pixel, as an oracle's
            seen.append(request)
            return (request.image * torch.tensor([0.8, 1.1, 0.9]) + 0.05).clamp(0, 1)

        whole, whole_views = grefine.img2img_epoch(fuze, cams, tex, model, histogram_matching=False)
        seen.clear()
        cropped, cropped_views = grefine.img2img_epoch(fuze, cams, tex, model, histogram_matching=False, crop=True)
        assert any(r.region is not None for r in seen)
        for r in seen:
            if r.region is not None:
                x, y, w, h = r.region
                assert r.image.shape == (h, w, 3) and r.mask.shape == r.hint.shape == (h, w)
                assert int(r.mask.sum()) == int(grender.view_geometry(fuze, cams[r.index], 128, 128).mask.sum())
        assert torch.allclose(cropped, whole, atol=1e-6)
        assert all(a.shape == b.shape == (128, 128, 3) for a, b in zip(cropped_views, whole_views))


class TestContentRegion:
    def test_golden_boxes(self):
        mask = torch.zeros(256, 256)
        mask[100:120, 30:200] = 1  # a wide band
        # 170 + 2 x 16 = 202 -> 208 wide; 20 + 32 = 52 -> at least half the view: 128 high; centred on the band
        assert grefine.content_region(mask, 256 * 256) == (11, 46, 208, 128)
        assert grefine.content_region(mask, 208 * 128) is None  # not smaller than the limit: the whole view
        corner = torch.zeros(256, 256)
        corner[0:4, 250:256] = 1
        assert grefine.content_region(corner, 256 * 256) == (128, 0, 128, 128)  # kept inside the view
        assert grefine.content_region(torch.zeros(64, 64), 64 * 64) is None
        assert grefine.content_region(mask, 256 * 256, margin=0) == (27, 46, 176, 128)  # 170 -> 176, centred

    def test_paint_region_is_compared_with_the_compact_canvas(self):
        mask = torch.zeros(256, 256)
        mask[100:120, 30:200] = 1
        assert grefine.paint_region(mask, "region") == (11, 46, 208, 128)  # 26624 px < 176² = 30976
        assert grefine.paint_region(mask, "compact") is None
        mask[20:230, 30:200] = 1
        assert grefine.paint_region(mask, "region") is None  # 208 x 248 > 176²: the compact canvas

    def test_fit_image_keeps_the_aspect(self):
        image = torch.rand(64, 64, 3)
        out = grefine.fit_image(image, 128, 64, fill=1.0)  # a square image in a 2:1 box: centred, white beside
        assert out.shape == (64, 128, 3)
        assert torch.equal(out[:, 32:96], image) and bool((out[:, :32] == 1).all()) and bool((out[:, 96:] == 1).all())
        tall = grefine.fit_image(image, 32, 64, fill=0.0)
        assert tall.shape == (64, 32, 3) and bool((tall[:16] == 0).all()) and bool((tall[48:] == 0).all())

    def test_crop_and_paste_round_trip(self):
        view = torch.rand(64, 64, 3)
        region = (8, 16, 32, 24)
        patch = grefine.crop_region(view, region)
        assert patch.shape == (24, 32, 3)
        assert torch.equal(grefine.paste_region(view, patch, region), view)
        painted = grefine.paste_region(view, torch.zeros(24, 32, 3), region)
        assert float(painted[16:40, 8:40].abs().max()) == 0.0 and torch.equal(painted[:16], view[:16])
        assert grefine.paste_region(view, patch, None) is patch
        with pytest.raises(grefine.RefineError, match="returned a 8x8 region, expected 32x24"):
            grefine.paste_region(view, torch.zeros(8, 8, 3), region)


class TestGeometryDevice:
    """Refinement geometry runs on the model's device; a device that lacks an op falls back to the CPU once."""

    def test_cpu_and_none(self):
        assert grender.geometry_device(None) == torch.device("cpu")
        assert grender.geometry_device("cpu") == torch.device("cpu")

    def test_a_device_that_cannot_rasterize_falls_back_with_one_log_line(self, caplog, monkeypatch):
        monkeypatch.setattr(grender.views, "_DEVICE_OK", {})
        with caplog.at_level("WARNING", logger="genesistex"):
            # meta tensors have no values: the probe's bool() of the coverage fails like a missing op would
            assert grender.geometry_device("meta") == torch.device("cpu")
            assert grender.geometry_device("meta") == torch.device("cpu")
        lines = [r for r in caplog.records if "geometry runs on the CPU" in r.getMessage()]
        assert len(lines) == 1 and "meta" in lines[0].getMessage()

    def test_epochs_run_on_the_fallback_and_give_the_cpu_result(self, fuze, monkeypatch):
        monkeypatch.setattr(grender.views, "_DEVICE_OK", {})
        size = 128
        cams = gcam.make_camera_set([(0, 90), (0, 270)], 64, 64)
        tex = torch.full((size, size, 3), 0.5)

        def model(request):
            assert request.image.device.type == "cpu"
            return request.image * 0.5 + 0.25

        a, _ = grefine.img2img_epoch(fuze, cams, tex, model, histogram_matching=False)
        b, _ = grefine.img2img_epoch(fuze, cams, tex, model, histogram_matching=False, device="meta")
        assert torch.equal(a, b) and b.device.type == "cpu"
