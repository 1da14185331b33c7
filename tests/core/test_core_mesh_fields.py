"""ComfyUI's core MESH in and out (nodes/_core_mesh.py), without a host: MESH-shaped objects by field name."""

import pytest
import torch

from comfyui_genesistex.gtex_core import geometry as gmesh
from comfyui_genesistex.nodes._core_mesh import comfy_mesh_fields, mesh_from_comfy


class CoreMesh:
    """The shape of ComfyUI core's MESH on newer hosts (v0.3.64's has only vertices and faces)."""

    def __init__(self, vertices, faces, uvs=None, vertex_colors=None, texture=None, vertex_counts=None,
                 face_counts=None):
        self.vertices, self.faces, self.uvs = vertices, faces, uvs
        self.vertex_colors, self.texture = vertex_colors, texture
        self.vertex_counts, self.face_counts = vertex_counts, face_counts


def _quad():
    """A unit square in the xy plane, two triangles, UVs = (x, y) in our v-up convention."""
    v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    f = torch.tensor([[0, 1, 2], [0, 2, 3]])
    return v, f, v[:, :2].clone()


class TestCoreMesh:
    def test_comfy_core_mesh(self):
        class CoreMesh:  # the shape of ComfyUI core's MESH: batched tensors
            vertices = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]])
            faces = torch.tensor([[[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]])

        m = mesh_from_comfy(CoreMesh())
        assert m.num_faces == 4

    def test_comfy_core_mesh_batch_refused(self):
        class CoreMesh:
            vertices = torch.zeros(2, 3, 3)
            faces = torch.zeros(2, 1, 3, dtype=torch.long)

        with pytest.raises(gmesh.MeshError, match="batch of 2"):
            mesh_from_comfy(CoreMesh())

    def test_uvs_follow_gltf_and_texture_rows_are_kept(self):
        v, f, uv_ours = _quad()
        uv_gltf = uv_ours.clone()
        uv_gltf[:, 1] = 1 - uv_gltf[:, 1]
        tex = torch.zeros(1, 8, 8, 3)
        tex[0, 0] = 1.0  # the image's top row: glTF v = 0, our v = 1
        m = mesh_from_comfy(CoreMesh(v[None], f[None], uvs=uv_gltf[None], texture=tex))
        assert torch.allclose(m.uvs, uv_ours)
        assert torch.equal(m.texture, tex[0])
        # the vertex at our v = 1 (y = 1) samples row 0 of the texture in both conventions
        top = int(torch.argmax(m.uvs[:, 1]))
        assert float(m.uvs[top, 1]) == 1.0 and float(uv_gltf[top, 1]) == 0.0

    def test_round_trip_through_core_fields(self):
        v, f, uv = _quad()
        tex = torch.rand(16, 16, 3)
        m = gmesh.mesh_from_arrays(v * 7 + 3, f, uvs=uv, texture=tex, source="quad")
        fields = comfy_mesh_fields(m)
        assert fields["vertices"].shape == (1, 4, 3) and fields["vertices"].dtype == torch.float32
        assert fields["faces"].shape == (1, 2, 3) and fields["faces"].dtype == torch.int64
        assert fields["uvs"].shape == (1, 4, 2) and fields["texture"].shape == (1, 16, 16, 3)
        assert torch.allclose(fields["vertices"][0], (v * 7 + 3), atol=1e-5)  # the user's units
        assert torch.allclose(fields["uvs"][0, :, 1], 1 - uv[:, 1])
        back = mesh_from_comfy(CoreMesh(**fields))
        assert torch.allclose(back.uvs, m.uvs, atol=1e-6) and torch.equal(back.texture, m.texture)
        assert torch.allclose(back.original_vertices(), m.original_vertices(), atol=1e-5)

    def test_fields_without_uvs_have_no_texture(self):
        v, f, _ = _quad()
        fields = comfy_mesh_fields(gmesh.mesh_from_arrays(v, f), torch.rand(1, 8, 8, 3))
        assert set(fields) == {"vertices", "faces"}

    def test_padded_batch_of_one_is_trimmed_to_its_counts(self):
        v, f, _ = _quad()
        pad_v = torch.cat([v, torch.full((3, 3), 99.0)])[None]
        pad_f = torch.cat([f, torch.zeros(2, 3, dtype=torch.long)])[None]
        m = mesh_from_comfy(CoreMesh(pad_v, pad_f, vertex_counts=torch.tensor([4]),
                                     face_counts=torch.tensor([2])))
        assert m.num_vertices == 4 and m.num_faces == 2
        assert float(m.original_vertices().max()) == pytest.approx(1.0, abs=1e-6)  # padding is not geometry

    def test_texture_without_uvs_and_vertex_colours_are_noted_and_logged_once(self, caplog):
        v, f, _ = _quad()
        with caplog.at_level("INFO", logger="genesistex"):
            m = mesh_from_comfy(CoreMesh(v[None], f[None], texture=torch.rand(1, 4, 4, 3),
                                         vertex_colors=torch.rand(1, 4, 3)))
        assert m.uvs is None and m.texture is None
        assert any("texture" in n and "no UVs" in n for n in m.notes)
        assert any("vertex colours" in n for n in m.notes)
        assert [r.getMessage() for r in caplog.records] == [f"MESH input: {n}" for n in m.notes]

    def test_batched_uvs_refused_with_the_batch_size(self):
        v, f, uv = _quad()
        with pytest.raises(gmesh.MeshError, match="batch of 2"):
            mesh_from_comfy(CoreMesh(v[None], f[None], uvs=torch.stack([uv, uv])))

    def test_channels_first_texture_refused_with_its_shape(self):
        v, f, uv = _quad()
        with pytest.raises(gmesh.MeshError, match=r"\(1, 3, 8, 8\)"):
            mesh_from_comfy(CoreMesh(v[None], f[None], uvs=uv[None], texture=torch.rand(1, 3, 8, 8)))
