import math

import pytest
import torch

from comfyui_genesistex.gtex_core.render import cameras as gcam


def cam(e, a, **kw):
    return gcam.make_camera_set([(e, a)], **kw)[0]


class TestOrbitConvention:
    @pytest.mark.parametrize("e,a,expected", [
        (0, 0, (0, 0, 1)), (0, 90, (1, 0, 0)), (0, 180, (0, 0, -1)), (0, 270, (-1, 0, 0)), (90, 0, (0, 1, 0)),
    ])
    def test_positions(self, e, a, expected):
        c = cam(e, a, distance=2.0)
        assert torch.allclose(c.position, torch.tensor(expected, dtype=torch.float64) * 2.0, atol=1e-12)

    def test_basis_orthonormal_and_right_handed(self):
        for e, a in [(0, 0), (30, 45), (90, 0), (-90, 120), (60, 315)]:
            r, u, f = cam(e, a).basis()
            m = torch.stack([r, u, f])
            assert torch.allclose(m @ m.T, torch.eye(3, dtype=torch.float64), atol=1e-12)
            # camera looks down -z: right x up = -forward
            assert torch.allclose(torch.cross(r, u, dim=0), -f, atol=1e-12)

    def test_front_view_image_orientation(self):
        c = cam(0, 0, width=64, height=64)
        xy, depth = c.project(torch.tensor([[0.0, 0, 0], [0.5, 0, 0], [0, 0.5, 0]], dtype=torch.float64), 64, 64)
        assert torch.allclose(xy[0], torch.tensor([32.0, 32.0], dtype=torch.float64))
        assert xy[1, 0] > 32  # +X appears on the right
        assert xy[2, 1] < 32  # +Y appears at the top (row 0)
        assert float(depth[0]) == pytest.approx(c.distance)

    def test_top_view_has_fixed_up(self):
        r, u, f = cam(90, 0).basis()
        assert torch.allclose(u, torch.tensor([0, 0, -1.0], dtype=torch.float64), atol=1e-12)

    def test_rays_match_projection(self):
        c = cam(20, 30, width=32, height=24)
        o, d = c.rays(32, 24)
        pts = o + d * 2.0
        xy, _ = c.project(pts.reshape(-1, 3), 32, 24)
        jj, ii = torch.meshgrid(torch.arange(24), torch.arange(32), indexing="ij")
        centres = torch.stack([ii + 0.5, jj + 0.5], -1).reshape(-1, 2).double()
        assert torch.allclose(xy, centres, atol=1e-9)


class TestFraming:
    def test_auto_distance_frames_unit_sphere(self):
        c = cam(0, 0, fov=40.0)
        assert c.distance == pytest.approx(1 / math.sin(math.radians(20)))

    def test_orthographic_is_parallel(self):
        c = cam(0, 0, projection="orthographic", ortho_half_height=1.0, width=64, height=64)
        near, far = c.project(torch.tensor([[0.5, 0.5, 0.5], [0.5, 0.5, -0.5]], dtype=torch.float64), 64, 64)[0]
        assert torch.allclose(near, far)
        assert torch.allclose(near, torch.tensor([48.0, 16.0], dtype=torch.float64))


class TestPresets:
    def test_paper_sets_sizes_and_order(self):
        assert gcam.preset_views("sampling") == ((0, 0), (0, 90), (0, 180), (0, 270))
        assert len(gcam.preset_views("inpainting")) == 13
        assert gcam.preset_views("inpainting")[0] == (90, 0)
        img2img = gcam.preset_views("img2img")
        assert len(img2img) == 8 and all(e == 0 for e, _ in img2img)
        assert sorted(a for _, a in img2img) == [0, 45, 90, 135, 180, 225, 270, 315]

    def test_unknown_preset(self):
        with pytest.raises(gcam.CameraError, match="unknown camera preset 'foo'"):
            gcam.preset_views("foo")


class TestBadInput:
    def test_mismatched_lists(self):
        with pytest.raises(gcam.CameraError, match="2 elevations and 3 azimuths"):
            gcam.views_from_lists([0, 10], [0, 90, 180])

    def test_single_elevation_broadcasts(self):
        assert gcam.views_from_lists([15], [0, 90]) == [(15, 0), (15, 90)]

    def test_unparsable_list(self):
        with pytest.raises(gcam.CameraError, match="azimuths"):
            gcam.parse_angle_list("0, ninety", "azimuths")

    @pytest.mark.parametrize("text", ["0, nan", "inf, 90", "0 -inf"])
    def test_non_finite_angles(self, text):
        # float() reads these; a NaN azimuth used to make a camera that sees nothing (a black texture)
        with pytest.raises(gcam.CameraError, match="is not a finite number"):
            gcam.parse_angle_list(text, "azimuths")

    @pytest.mark.parametrize("kw", [{"fov": float("nan")}, {"distance": float("nan")},
                                    {"ortho_half_height": float("inf")}])
    def test_non_finite_settings(self, kw):
        with pytest.raises(gcam.CameraError, match="must be a finite number"):
            gcam.make_camera_set([(0, 0)], **kw)

    def test_non_finite_azimuth_in_views(self):
        with pytest.raises(gcam.CameraError, match="view 1: azimuth must be a finite number"):
            gcam.make_camera_set([(0, 0), (0, float("inf"))])

    @pytest.mark.parametrize("w,h,msg", [(0, 512, "width must be a positive"), (512, -8, "height must be a positive"),
                                         (500, 512, "width must be a multiple of 8.*use 504")])
    def test_sizes(self, w, h, msg):
        with pytest.raises(gcam.CameraError, match=msg):
            gcam.make_camera_set([(0, 0)], w, h)

    def test_distance_inside_sphere(self):
        with pytest.raises(gcam.CameraError, match="inside the mesh"):
            gcam.make_camera_set([(0, 0)], distance=0.5)

    def test_negative_distance(self):
        with pytest.raises(gcam.CameraError, match="distance must be positive"):
            gcam.make_camera_set([(0, 0)], distance=-1)

    def test_elevation_range(self):
        with pytest.raises(gcam.CameraError, match="elevation must lie in"):
            gcam.make_camera_set([(95, 0)])

    def test_empty(self):
        with pytest.raises(gcam.CameraError, match="empty"):
            gcam.make_camera_set([])


class TestResized:
    """A resized set keeps the user's settings: the smaller side keeps its fov whatever the aspect."""

    def test_resizing_keeps_the_users_fov(self):
        tall = gcam.make_camera_set(gcam.PAPER_SAMPLING, 512, 768, fov=40.0)
        assert tall[0].fov > 40.0  # vertical fov of a tall image is wider than the smaller side's
        square = tall.resized(256, 256)
        assert (square.width, square.height) == (256, 256)
        assert square[0].fov == pytest.approx(40.0)
        assert square.views == tall.views and square.name == tall.name
        assert square.settings == tall.settings
        # and back: a round trip gives the original cameras
        assert tall.resized(256, 256).resized(512, 768) == tall

    def test_ortho_and_distance_kept(self):
        s = gcam.make_camera_set([(30, 45)], 256, 512, projection="orthographic", ortho_half_height=1.2, distance=4)
        r = s.resized(512, 512)
        assert r[0].ortho_half_height == pytest.approx(1.2) and r[0].distance == 4.0
        assert r[0].projection == "orthographic"

    def test_with_views_shares_size_and_settings(self):
        s = gcam.make_camera_set([(0, 0)], 512, 768, fov=30.0)
        other = s.with_views(gcam.PAPER_INPAINTING, name="inpainting")
        assert len(other) == 13 and (other.width, other.height) == (512, 768)
        assert other.settings == s.settings and other[0].fov == s[0].fov

    def test_bare_camera_set_resizes_camera_by_camera(self):
        made = gcam.make_camera_set([(0, 0), (0, 90)], 512, 768, fov=40.0)
        bare = gcam.CameraSet(made.cameras, 512, 768)
        assert bare.resized(256, 256)[0].fov == pytest.approx(40.0)

    def test_subset_keeps_settings(self):
        s = gcam.make_camera_set(gcam.PAPER_SAMPLING, 512, 768, fov=50.0)
        assert s.subset([2]).resized(512, 512)[0].fov == pytest.approx(50.0)
