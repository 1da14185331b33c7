"""Bake Views: any per-view images merged into texture space with the sampler's merge. An oracle estimator returns
the true per-view channels of a mesh with known maps; the bake recovers each map on the covered texels as well as
the sampler's own bake does on the same views."""

from __future__ import annotations

import math

import pytest
import torch

from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.refine import channels as gchannels
from comfyui_genesistex.gtex_core.render.cameras import PAPER_INPAINTING, make_camera_set
from comfyui_genesistex.nodes import material_nodes

SIZE = 256


@pytest.fixture(scope="module")
def scene(mesh_path):
    """spot (xatlas UVs), 13 cameras of 192², and true maps: a smooth colour field, a roughness ramp, and the
    surface normals (world frame) as the normal map."""
    mesh, _ = guv.ensure_uvs(gloading.load_mesh(mesh_path("spot.obj")), "xatlas", guv.UnwrapOptions(texture_size=SIZE))
    cameras = make_camera_set(PAPER_INPAINTING, 192, 192)
    texels = grender.texel_geometry(mesh, SIZE)
    pos, nrm = texels.position, texels.normal
    albedo = 0.5 + 0.35 * torch.stack([torch.sin(3 * pos[..., 0]), torch.cos(2 * pos[..., 1]),
                                       torch.sin(2 * pos[..., 2] + 1)], dim=-1)
    rough = (0.2 + 0.6 * (pos[..., 1:2] + 1) / 2).expand(-1, -1, 3)
    normal = nrm * 0.5 + 0.5
    views = [grender.view_geometry(mesh, cam, 192, 192) for cam in cameras]
    return mesh, cameras, views, {"albedo": albedo.clamp(0, 1).float(), "roughness": rough.float(),
                                  "normal": normal.float()}, texels


def _oracle(views, truth: torch.Tensor) -> torch.Tensor:
    """The per-view images of a true map: what an estimator that is always right returns."""
    return torch.stack([grender.render_texture(v, truth) for v in views])


def _psnr(a: torch.Tensor, b: torch.Tensor, where: torch.Tensor) -> float:
    mse = float(((a - b)[where] ** 2).mean())
    return 10 * math.log10(1.0 / max(mse, 1e-12))


class TestBakeChannel:
    @pytest.mark.parametrize("name, kind", [("albedo", "colour"), ("roughness", "data")])
    def test_it_recovers_the_map_as_well_as_the_samplers_bake(self, scene, name, kind):
        mesh, cameras, views, truth, texels = scene
        images = _oracle(views, truth[name])
        baked, coverage = gchannels.bake_channel(mesh, cameras, images, SIZE, kind, fill=False)
        sampler, sampler_coverage = grender.bake_views(mesh, cameras, images, SIZE, views=views)
        assert torch.equal(coverage, sampler_coverage) and coverage.float().mean() > 0.3
        ours, theirs = _psnr(baked, truth[name], coverage), _psnr(sampler, truth[name], coverage)
        assert ours > 30 and ours > theirs - 0.1, (ours, theirs)

    def test_normals_per_camera_come_back_in_the_world_frame(self, scene):
        mesh, cameras, views, truth, _ = scene
        images = torch.stack([grender.normal_map(v) for v in views])  # camera-frame normals, as estimators give
        baked, coverage = gchannels.bake_channel(mesh, cameras, images, SIZE, "normal_camera", fill=False,
                                                 tangent_space=False)
        got, want = baked * 2 - 1, truth["normal"] * 2 - 1
        cos = (got * want).sum(-1)[coverage].clamp(-1, 1)
        angle = torch.rad2deg(torch.acos(cos))
        assert float(angle.mean()) < 3.0 and float(angle.quantile(0.95)) < 8.0
        assert torch.allclose(got[coverage].norm(dim=-1), torch.ones(int(coverage.sum())), atol=1e-4)

    def test_a_mask_leaves_a_views_pixels_out(self, scene):
        """Where view 0's mask is 0, the texels only it sees are not covered; a wrong image there is not baked."""
        mesh, cameras, views, truth, _ = scene
        images = _oracle(views, truth["roughness"])
        masks = torch.ones(images.shape[:3])
        wrong = images.clone()
        wrong[0] = 1.0  # view 0's image is wrong everywhere ...
        masks[0] = 0.0  # ... and masked out
        baked, coverage = gchannels.bake_channel(mesh, cameras, wrong, SIZE, "data", masks=masks, fill=False)
        full, full_coverage = gchannels.bake_channel(mesh, cameras, images, SIZE, "data", fill=False)
        assert bool((coverage <= full_coverage).all())
        assert _psnr(baked, truth["roughness"], coverage) > 30

    def test_colour_is_merged_in_linear_light(self):
        a, b = torch.tensor([0.2]), torch.tensor([0.8])
        mixed = gchannels.linear_to_srgb((gchannels.srgb_to_linear(a) + gchannels.srgb_to_linear(b)) / 2)
        assert 0.58 < float(mixed) < 0.62  # the sRGB mean would be 0.5
        x = torch.linspace(0, 1, 101)
        assert torch.allclose(gchannels.linear_to_srgb(gchannels.srgb_to_linear(x)), x, atol=1e-5)

    def test_fill_gives_every_chart_texel_a_unit_normal(self, scene):
        mesh, cameras, views, _, _ = scene
        images = torch.stack([grender.normal_map(v) for v in views[:2]])
        baked, coverage = gchannels.bake_channel(mesh, make_camera_set(PAPER_INPAINTING[:2], 192, 192), images, SIZE,
                                                 "normal_camera", tangent_space=False)
        charts = guv.chart_mask(mesh, SIZE, SIZE)
        assert bool((~coverage & charts).any())  # two views leave texels unseen
        assert torch.allclose((baked * 2 - 1)[charts].norm(dim=-1), torch.ones(int(charts.sum())), atol=1e-3)

    def test_unseen_texels_of_a_tangent_map_keep_the_surfaces_normal(self, scene):
        """A neighbour's tangent-space value would be read in another frame across a chart seam (a visible line
        in a renderer): what no view saw is the unperturbed normal."""
        mesh, cameras, views, _, _ = scene
        images = torch.stack([grender.normal_map(v) for v in views[:2]])
        baked, coverage = gchannels.bake_channel(mesh, make_camera_set(PAPER_INPAINTING[:2], 192, 192), images, SIZE,
                                                 "normal_camera")
        unseen = ~coverage & guv.chart_mask(mesh, SIZE, SIZE)
        assert bool(unseen.any())
        assert torch.equal(baked[unseen], torch.tensor([0.5, 0.5, 1.0]).expand(int(unseen.sum()), 3))

    def test_the_surfaces_own_normals_are_a_flat_tangent_map(self, scene):
        """Views of the mesh's own normals: the tangent-space map is (0, 0, 1) on the covered texels, up to the
        rasterization's interpolation."""
        mesh, cameras, views, _, _ = scene
        images = torch.stack([grender.normal_map(v) for v in views])
        baked, coverage = gchannels.bake_channel(mesh, cameras, images, SIZE, "normal_camera", fill=False)
        z = (baked * 2 - 1)[coverage][:, 2]
        assert float(torch.rad2deg(torch.acos(z.clamp(-1, 1))).mean()) < 3.0

    def test_a_tilt_along_the_tangent_shows_in_x(self, scene):
        """World normals tilted towards each texel's tangent (+u) read as +x in the map."""
        from comfyui_genesistex.gtex_core.geometry.tangents import vertex_tangents

        mesh, _, _, _, texels = scene
        frame = torch.from_numpy(vertex_tangents(mesh.vertices.numpy(), mesh.export_normals.numpy(),
                                                 mesh.uvs.numpy(), mesh.faces.numpy()))
        frags = grender.rasterize_uv(mesh, SIZE)
        t = grender.interpolate(frame[:, :3], mesh.faces, frags)
        n = grender.interpolate(mesh.export_normals, mesh.faces, frags)
        tilted = n + 0.5 * (t - n * (n * t).sum(-1, keepdim=True))
        tilted = tilted / tilted.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        local = gchannels.tangent_space_normals(mesh, tilted * 0.5 + 0.5) * 2 - 1
        inside = frags.mask
        assert float(local[inside][:, 0].mean()) > 0.4 and float(local[inside][:, 1].abs().mean()) < 0.05
        assert torch.allclose(local[~inside], torch.tensor([0.0, 0.0, 1.0]), atol=1e-6)

    @pytest.mark.parametrize("bad, match", [
        (dict(kind="paint"), "channel kind must be one of"),
        (dict(images=torch.zeros(3, 8, 8, 3)), "batch of 13 views"),
        (dict(masks=torch.ones(13, 4, 4)), "masks must have shape"),
    ])
    def test_what_does_not_fit_is_named(self, scene, bad, match):
        mesh, cameras, views, truth, _ = scene
        args = dict(images=torch.zeros(13, 8, 8, 3), kind="data", masks=None) | bad
        with pytest.raises(gchannels.ChannelBakeError, match=match):
            gchannels.bake_channel(mesh, cameras, args["images"], 64, args["kind"], args["masks"])


class TestBakeViewsNode:
    def test_it_returns_a_texture_and_coverage(self, scene):
        mesh, cameras, views, truth, _ = scene
        images = _oracle(views, truth["albedo"])
        texture, coverage = material_nodes.GTexBakeViews().bake(mesh, cameras, images, "colour", 128)
        assert texture.shape == (1, 128, 128, 3) and coverage.shape == (1, 128, 128)
        assert 0 <= float(texture.min()) and float(texture.max()) <= 1
        assert set(coverage.unique().tolist()) <= {0.0, 1.0}

    def test_one_image_per_camera(self, scene):
        mesh, cameras, _, _, _ = scene
        with pytest.raises(material_nodes.NodeInputError, match="one image per camera"):
            material_nodes.GTexBakeViews().bake(mesh, cameras, torch.zeros(2, 8, 8, 3), "colour", 64)

    def test_nan_images_are_refused_before_any_work(self, scene):
        mesh, cameras, _, _, _ = scene
        images = torch.zeros(13, 8, 8, 3)
        images[0, 0, 0, 0] = float("nan")
        with pytest.raises(material_nodes.NodeInputError, match="NaN"):
            material_nodes.GTexBakeViews().bake(mesh, cameras, images, "colour", 64)
