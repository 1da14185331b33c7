"""The rasterizer against a brute-force float64 ray cast."""

import numpy as np
import pytest
import torch
import trimesh

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core.render import cameras as gcam
from comfyui_genesistex.gtex_core.render import raster


def ray_cast(mesh, camera, width, height):
    """Möller-Trumbore over all faces for every pixel-centre ray, float64. Returns face id, depth, edge distance."""
    o, d = camera.rays(width, height)
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    v = mesh.vertices.double()[mesh.faces]  # (F, 3, 3)
    e1, e2 = v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
    p = torch.cross(d[:, None], e2[None], dim=-1)
    det = (e1[None] * p).sum(-1)
    inv = 1.0 / det
    s = o[:, None] - v[None, :, 0]
    u = (s * p).sum(-1) * inv
    q = torch.cross(s, e1[None].expand_as(s), dim=-1)
    w = (d[:, None] * q).sum(-1) * inv
    t = (e2[None] * q).sum(-1) * inv
    hit = (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0) & (det.abs() > 1e-15)
    t = torch.where(hit, t, torch.full_like(t, np.inf))
    tmin, fid = t.min(dim=1)
    fid = torch.where(torch.isfinite(tmin), fid, torch.full_like(fid, -1))
    bary_min = torch.stack([1 - u - w, u, w], -1).gather(1, fid.clamp_min(0)[:, None, None].expand(-1, 1, 3))[:, 0]
    forward = camera.basis()[2]
    depth = tmin * (d @ forward)
    return fid.reshape(height, width), depth.reshape(height, width), bary_min.min(-1).values.reshape(height, width)


def small_meshes():
    sphere = trimesh.creation.icosphere(2)
    box = trimesh.creation.box(extents=(0.6, 0.6, 0.6)).apply_translation((0.3, 0.2, 0.9))
    two = trimesh.util.concatenate([trimesh.creation.icosphere(1), box])
    torus = trimesh.creation.torus(1.0, 0.35, major_sections=24, minor_sections=12)
    return {"icosphere": sphere, "occluding pair": two, "torus": torus}


@pytest.mark.parametrize("name", list(small_meshes()))
@pytest.mark.parametrize("view", [(0, 0), (35, 120), (90, 0), (-60, 250)])
@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_matches_ray_cast(name, view, projection):
    tm = small_meshes()[name]
    m = gmesh.mesh_from_arrays(tm.vertices, tm.faces)
    c = gcam.make_camera_set([view], 48, 40, projection=projection, fov=35)[0]
    frags = raster.rasterize_view(m.vertices, m.faces, c, 48, 40)
    fid, depth, edge = ray_cast(m, c, 48, 40)
    # Pixels whose ray passes within 1e-6 (barycentric) of an edge may legitimately go to either face.
    clear = edge > 1e-6
    assert (frags.face_id[clear] == fid[clear]).all()
    both = (fid >= 0) & (frags.face_id >= 0) & clear
    assert torch.allclose(frags.depth[both].double(), depth[both], atol=1e-5)
    # coverage identical away from silhouettes
    assert ((frags.face_id >= 0) == (fid >= 0))[clear].all()


def test_perspective_correct_barycentrics():
    tm = trimesh.creation.icosphere(1)
    m = gmesh.mesh_from_arrays(tm.vertices, tm.faces)
    c = gcam.make_camera_set([(20, 40)], 64, 64, fov=60)[0]
    frags = raster.rasterize_view(m.vertices, m.faces, c, 64, 64)
    pts = raster.interpolate(m.vertices, m.faces, frags)[frags.mask]
    # the interpolated 3D point lies on the pixel's ray at the reported depth
    o, d = c.rays(64, 64)
    forward = c.basis()[2]
    expected = o[frags.mask] + d[frags.mask] * (frags.depth[frags.mask].double() / (d[frags.mask] @ forward))[:, None]
    assert torch.allclose(pts.double(), expected, atol=1e-5)
    assert torch.allclose(frags.bary[frags.mask].sum(-1), torch.ones(int(frags.mask.sum())), atol=1e-6)


def test_no_cracks_between_subpixel_triangles():
    # a square made of thousands of sub-pixel triangles covers exactly the pixels of one big square
    grid = trimesh.creation.box(extents=(1.0, 1.0, 1e-3))
    fine = grid.subdivide_to_size(0.004)
    m = gmesh.mesh_from_arrays(fine.vertices, fine.faces)
    c = gcam.make_camera_set([(0, 0)], 128, 128, projection="orthographic", ortho_half_height=1.0)[0]
    frags = raster.rasterize_view(m.vertices, m.faces, c, 128, 128)
    ref = gmesh.mesh_from_arrays(grid.vertices, grid.faces)
    ref_frags = raster.rasterize_view(ref.vertices, ref.faces, c, 128, 128)
    assert m.num_faces > 20000
    assert torch.equal(frags.mask, ref_frags.mask)


def test_chunking_does_not_change_result():
    tm = trimesh.creation.icosphere(3)
    m = gmesh.mesh_from_arrays(tm.vertices, tm.faces)
    c = gcam.make_camera_set([(10, 10)], 96, 96)[0]
    xy, depth = c.project(m.vertices.double(), 96, 96)
    a = raster.rasterize(xy, depth, m.faces, 96, 96)
    b = raster.rasterize(xy, depth, m.faces, 96, 96, chunk=997)
    assert torch.equal(a.face_id, b.face_id)


def test_interpolate_background_is_zero():
    tm = trimesh.creation.icosphere(1)
    m = gmesh.mesh_from_arrays(tm.vertices, tm.faces)
    c = gcam.make_camera_set([(0, 0)], 32, 32, distance=4)[0]
    frags = raster.rasterize_view(m.vertices, m.faces, c, 32, 32)
    out = raster.interpolate(torch.ones(m.num_vertices, 2), m.faces, frags)
    assert out.shape == (32, 32, 2)
    assert torch.equal(out[~frags.mask], torch.zeros(int((~frags.mask).sum()), 2))
    assert torch.allclose(out[frags.mask], torch.ones(int(frags.mask.sum()), 2))


def test_coverage_count_detects_overlap():
    xy = torch.tensor([[0, 0], [10, 0], [0, 10], [10, 10]], dtype=torch.float64)
    # two triangles sharing an edge: no texel counted twice
    shared = raster.coverage_count(xy, torch.tensor([[0, 1, 2], [1, 3, 2]]), 10, 10)
    assert int(shared.max()) == 1 and int((shared == 1).sum()) > 80
    # the same triangle twice: every covered texel counted twice
    stacked = raster.coverage_count(xy, torch.tensor([[0, 1, 2], [0, 1, 2]]), 10, 10)
    assert int(stacked.max()) == 2


def test_bad_shapes():
    with pytest.raises(ValueError, match=r"xy must have shape \(V, 2\)"):
        raster.rasterize(torch.zeros(3, 3), torch.ones(3), torch.tensor([[0, 1, 2]]), 8, 8)


def test_far_surface_never_wins_orthographic_box():
    """Regression: the farthest depth level used to round up and overflow the int64 key, so the back face of an
    axis-aligned box won the depth test."""
    box = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    m = gmesh.mesh_from_arrays(box.vertices, box.faces)
    for projection in ("orthographic", "perspective"):
        c = gcam.make_camera_set([(0, 0)], 64, 64, projection=projection)[0]
        frags = raster.rasterize_view(m.vertices, m.faces, c, 64, 64)
        fid, depth, edge = ray_cast(m, c, 64, 64)
        clear = edge > 1e-6
        assert (frags.face_id[clear] == fid[clear]).all(), projection
