"""Node-layer input checks (importable without ComfyUI): one error type, the UI fix added by the node layer."""

import pytest
import torch
import trimesh

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.gtex_core.errors import GTexError
from comfyui_genesistex.nodes import _checks


class TestRequireUvs:
    def test_names_the_node_and_the_fix(self):
        s = trimesh.creation.icosphere(1)
        m = gmesh.mesh_from_arrays(s.vertices, s.faces)
        with pytest.raises(gmesh.MissingUVsError) as info:
            _checks.require_uvs(m, "GTexTextureSpaceSampler", "texture-space sampling")
        text = str(info.value)
        assert text.startswith("GTexTextureSpaceSampler:") and "GTexUVUnwrap" in text and "texture-space" in text
        assert isinstance(info.value, GTexError)

    def test_returns_the_uvs(self):
        s = trimesh.creation.box()
        uvs = torch.rand(len(s.vertices), 2)
        m = gmesh.mesh_from_arrays(s.vertices, s.faces, uvs=uvs)
        assert torch.equal(_checks.require_uvs(m, "N", "x"), m.uvs)


class TestSingleTexture:
    def test_batch_refused_with_the_fix(self):
        with pytest.raises(_checks.NodeInputError, match="batch of 2.*ImageFromBatch"):
            _checks.single_texture(torch.zeros(2, 8, 8, 3))

    def test_shape_refused(self):
        with pytest.raises(GTexError, match=r"\(1, H, W, 3\)"):
            _checks.single_texture(torch.zeros(8, 8, 3))

    def test_drops_alpha_and_batch(self):
        out = _checks.single_texture(torch.rand(1, 4, 4, 4))
        assert out.shape == (4, 4, 3) and out.dtype == torch.float32

    def test_nan_and_infinity_refused_naming_the_node(self):
        # clamp keeps NaN, so such a texture used to reach sampling, rendering or export unchecked
        tex = torch.rand(1, 8, 8, 3)
        tex[0, 0, 0, 2] = float("nan")
        tex[0, 1, :2] = float("inf")
        with pytest.raises(_checks.NodeInputError, match=r"^GTexRenderViews: texture has NaN values at 1 and "
                                                         r"infinite values at 2 texels \(of 64\); give values in "):
            _checks.single_texture(tex, node="GTexRenderViews")
        with pytest.raises(_checks.NodeInputError, match="^texture has NaN values"):
            _checks.single_texture(tex)
        tex[torch.isinf(tex)] = 0.5
        tex[0, 0, 0, 2] = 0.5
        assert torch.equal(_checks.single_texture(tex), tex[0])
