"""Mirrored and stacked UVs are kept: the faces sharing texels go into layers, and every surface point of a shared
texel paints it (uv/shared_texels.py, the UV policy, the instance layers of the data model)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from comfyui_genesistex.gtex_core import export as gexport
from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core import loading as gloading
from comfyui_genesistex.gtex_core import render as grender
from comfyui_genesistex.gtex_core import uv as guv
from comfyui_genesistex.gtex_core.uv import shared_texels


def _mirrored_planes():
    """Two square plates on opposite sides (x = -1 facing -x, x = +1 facing +x), laid on the same texels, the
    second mirrored (its UVs flipped in u), as a symmetric character's halves are."""
    v, f, uv = [], [], []
    for side in (-1.0, 1.0):
        base = len(v)
        for y, z in ((-0.8, -0.8), (0.8, -0.8), (0.8, 0.8), (-0.8, 0.8)):
            v.append((side, y, z))
            u = (z + 0.8) / 1.6 * 0.8 + 0.1
            uv.append((u if side < 0 else 1 - u, (y + 0.8) / 1.6 * 0.8 + 0.1))
        quad = [(0, 1, 2), (0, 2, 3)] if side > 0 else [(0, 2, 1), (0, 3, 2)]
        f += [tuple(base + k for k in tri) for tri in quad]
    return gmesh.mesh_from_arrays(np.array(v), np.array(f), uvs=np.array(uv), source="plates")


class TestLayers:
    def test_the_duck_keeps_its_uvs_in_layers(self, mesh_path):
        mesh = gloading.load_mesh(mesh_path("Duck.glb"))
        kept, report = guv.ensure_uvs(mesh, "keep")
        assert kept.uvs is mesh.uvs  # the file's own layout, as the file has it
        assert "94% of its covered texels are shared by mirrored or stacked faces" in report
        faces = torch.cat([kept.texel_faces, *kept.shared_texel_layers]).sort().values
        assert torch.equal(faces, torch.arange(mesh.num_faces))  # every face in exactly one layer
        assert len(kept.instance_layers()) == 1 + len(kept.shared_texel_layers)

    def test_xatlas_still_gives_each_face_its_own_texels(self, mesh_path):
        mesh = gloading.load_mesh(mesh_path("Duck.glb"))
        unwrapped, report = guv.ensure_uvs(mesh, "xatlas")
        assert unwrapped.shared_texel_layers == () and "always" in report

    def test_new_uvs_or_faces_drop_the_layers(self):
        kept, _ = guv.ensure_uvs(_mirrored_planes(), "keep")
        assert len(kept.shared_texel_layers) == 1
        assert kept.replace(uvs=kept.uvs.clone()).shared_texel_layers == ()
        assert kept.replace(source="x").shared_texel_layers == kept.shared_texel_layers

    def test_a_chart_folded_onto_itself_is_still_unwrapped(self):
        # one connected chart (shared vertices, one orientation) whose third triangle lies over the first two
        v = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), (0.5, 1.5, 0.5)], float)
        f = np.array([(0, 1, 2), (1, 3, 2), (2, 4, 3)])
        uv = np.array([(0.1, 0.1), (0.5, 0.1), (0.1, 0.5), (0.5, 0.5), (0.2, 0.15)])
        mesh = gmesh.mesh_from_arrays(v, f, uvs=uv, source="folded")
        found = shared_texels.shared_texel_layers(mesh)
        assert found is not None and found.layers == () and found.residual > 0.02
        _, report = guv.ensure_uvs(mesh, "keep")
        assert report.startswith("unwrapped with xatlas because UV charts overlap")


class TestPainting:
    @pytest.mark.parametrize("azimuth", [90.0, 270.0])
    def test_a_shared_texel_is_painted_from_either_side(self, azimuth):
        """A view that sees only one plate paints the texels both plates share: each side is a surface point."""
        kept, _ = guv.ensure_uvs(_mirrored_planes(), "keep")
        cameras = grender.cameras.make_camera_set([(0.0, azimuth)], 64, 64)
        image = torch.full((1, 64, 64, 3), 0.7)
        _, coverage = grender.bake_views(kept, cameras, image, 64)
        chart = grender.texel_geometry(kept, 64).mask
        assert float(coverage[chart].float().mean()) > 0.9

    def test_without_the_layers_one_side_would_paint_nothing(self):
        plates = _mirrored_planes()  # UVs not through the policy: one surface point per texel
        seen = []
        for azimuth in (90.0, 270.0):
            cameras = grender.cameras.make_camera_set([(0.0, azimuth)], 64, 64)
            _, coverage = grender.bake_views(plates, cameras, torch.full((1, 64, 64, 3), 0.7), 64)
            seen.append(float(coverage.float().sum()))
        assert min(seen) < 0.1 * max(seen)

    def test_the_file_comes_back_in_its_own_layout(self, mesh_path, tmp_path):
        mesh = gloading.load_mesh(mesh_path("Duck.glb"))
        kept, _ = guv.ensure_uvs(mesh, "keep")
        assert gexport.write_back_applies(kept)  # written into the user's document, its UVs untouched
        gexport.export_mesh(kept, torch.rand(64, 64, 3), str(tmp_path), "duck")
