"""The estimate nodes' reading of Marigold's predictions: an intrinsic decomposition (image by image, targets in
their declared order and spaces) split into sRGB colour images and data channels, a normals model's predictions as
unit camera-frame normal images; a missing diffusers and a folder of the other kind are named."""

from __future__ import annotations

import sys

import pytest
import torch

from comfyui_genesistex.gtex_core.refine import channels as gchannels
from comfyui_genesistex.gtex_core.refine import intrinsics
from comfyui_genesistex.headless.testing import tiny_marigold
from comfyui_genesistex.nodes import _marigold


def _prediction(images: int, values: list[float]) -> torch.Tensor:
    """(N * T, 3, 4, 4): target k of every image filled with values[k] (channel c adds c / 10)."""
    out = torch.zeros(images * len(values), 3, 4, 4)
    for i in range(images):
        for k, v in enumerate(values):
            for c in range(3):
                out[i * len(values) + k, c] = v + c / 10
    return out


class TestSplitTargets:
    def test_appearance_albedo_and_stacked_material(self):
        got = intrinsics.split_targets(_prediction(2, [0.5, 0.2]), tiny_marigold.APPEARANCE, 2)
        assert set(got) == {"albedo", "roughness", "metallicity"}
        assert got["albedo"].shape == (2, 4, 4, 3)
        assert torch.allclose(got["albedo"][0, 0, 0], torch.tensor([0.5, 0.6, 0.7]))  # sRGB: as predicted
        assert torch.allclose(got["roughness"], torch.full((2, 4, 4), 0.2))  # channel 0 of "material"
        assert torch.allclose(got["metallicity"], torch.full((2, 4, 4), 0.3))  # channel 1, linear data as is

    def test_lighting_linear_targets_up_to_scale(self):
        pred = _prediction(1, [0.25, 0.1, 0.05])
        got = intrinsics.split_targets(pred, tiny_marigold.LIGHTING, 1)
        # albedo is linear: shown in sRGB; shading is up to scale: its peak becomes 1, then sRGB
        assert torch.allclose(got["albedo"][0, 0, 0], gchannels.linear_to_srgb(torch.tensor([0.25, 0.35, 0.45])))
        assert float(got["shading"].max()) == pytest.approx(1.0)

    def test_images_come_one_after_another(self):
        pred = torch.cat([_prediction(1, [0.1, 0.0]), _prediction(1, [0.9, 0.0])])
        got = intrinsics.split_targets(pred, tiny_marigold.APPEARANCE, 2)
        assert float(got["albedo"][0].mean()) < 0.3 < float(got["albedo"][1].mean())

    @pytest.mark.parametrize("props, images, match", [({}, 1, "name no targets"),
                                                      (tiny_marigold.APPEARANCE, 3, "for 3 image")])
    def test_what_does_not_fit_is_named(self, props, images, match):
        with pytest.raises(intrinsics.IntrinsicsError, match=match):
            intrinsics.split_targets(_prediction(2, [0.5, 0.2]), props, images)


class TestCameraNormals:
    def test_unit_normals_encoded_in_the_camera_frame(self):
        pred = torch.zeros(2, 3, 4, 5)
        pred[:, 2] = 0.5  # half-length, facing the camera
        pred[1, 0, 0, 0], pred[1, 2, 0, 0] = -0.6, 0.8
        got = intrinsics.camera_normals(pred, 2)
        assert got.shape == (2, 4, 5, 3)
        assert torch.allclose(got[0, 1, 1], torch.tensor([0.5, 0.5, 1.0]))  # normalised: z = 1
        assert torch.allclose(got[1, 0, 0], torch.tensor([0.2, 0.5, 0.9]))  # x right stays x: (-0.6, 0, 0.8)
        assert torch.allclose((got * 2 - 1).norm(dim=-1), torch.ones(2, 4, 5), atol=1e-6)

    def test_a_zero_prediction_faces_the_camera(self):
        got = intrinsics.camera_normals(torch.zeros(1, 3, 2, 2), 1)
        assert torch.allclose(got, torch.tensor([0.5, 0.5, 1.0]).expand(1, 2, 2, 3))

    def test_a_prediction_per_image_is_required(self):
        with pytest.raises(intrinsics.IntrinsicsError, match="for 3 image"):
            intrinsics.camera_normals(torch.zeros(2, 3, 4, 4), 3)


def test_without_diffusers_the_error_names_the_package(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "diffusers", None)
    with pytest.raises(_marigold.NodeInputError, match="needs the diffusers package"):
        _marigold.pipeline("GTexMaterialEstimate", str(tmp_path), "intrinsics", torch.float32)


@pytest.mark.parametrize("found, kind, match", [
    ("MarigoldNormalsPipeline", "intrinsics", "is a MarigoldNormalsPipeline, not a MarigoldIntrinsicsPipeline; it "
                                              "is a normals model: use it in the normals node"),
    ("MarigoldIntrinsicsPipeline", "normals", "use it in the intrinsics node"),
    ("MarigoldPipeline", "normals", "is a MarigoldPipeline, not a MarigoldNormalsPipeline$")])
def test_a_folder_of_another_kind_is_named_before_loading(tmp_path, found, kind, match):
    (tmp_path / "model_index.json").write_text(f'{{"_class_name": "{found}"}}')
    with pytest.raises(_marigold.NodeInputError, match=match):
        _marigold.pipeline("GTexNormalEstimate", str(tmp_path), kind, torch.float32)


def test_the_tiny_pipeline_runs_and_predicts_its_targets(tmp_path):
    """The fixture in diffusers' own layout loads with from_pretrained and predicts (N * T, 3, H, W)."""
    from diffusers import MarigoldIntrinsicsPipeline

    folder = tiny_marigold.write_tiny_marigold(tmp_path / "tiny")
    assert (folder / "model_index.json").is_file() and (folder / "unet" / "config.json").is_file()
    pipe = MarigoldIntrinsicsPipeline.from_pretrained(str(folder), local_files_only=True)
    pipe.set_progress_bar_config(disable=True)
    out = pipe(torch.rand(2, 3, 24, 32), num_inference_steps=1, output_type="pt").prediction
    assert out.shape == (4, 3, 24, 32) and 0 <= float(out.min()) and float(out.max()) <= 1


def test_the_tiny_normals_pipeline_predicts_unit_normals(tmp_path):
    from diffusers import MarigoldNormalsPipeline

    folder = tiny_marigold.write_tiny_marigold(tmp_path / "tiny", "normals")
    pipe = MarigoldNormalsPipeline.from_pretrained(str(folder), local_files_only=True)
    pipe.set_progress_bar_config(disable=True)
    out = pipe(torch.rand(2, 3, 24, 32), num_inference_steps=1, output_type="pt").prediction
    assert out.shape == (2, 3, 24, 32)
    assert torch.allclose(out.norm(dim=1), torch.ones(2, 24, 32), atol=1e-3)


def test_pipeline_folders_are_listed_from_every_marigold_path(monkeypatch, tmp_path):
    """models/marigold is listed even when extra_model_paths.yaml named another marigold folder first; only folders
    holding a model_index.json are models."""
    import types

    models, extra = tmp_path / "models", tmp_path / "elsewhere"
    for folder, name in ((models / "marigold", "a"), (extra, "b"), (extra, "not_a_model")):
        (folder / name).mkdir(parents=True)
        if name != "not_a_model":
            (folder / name / "model_index.json").write_text("{}")
    fake = types.SimpleNamespace(models_dir=str(models), folder_names_and_paths={"marigold": ([str(extra)], set())})
    monkeypatch.setitem(sys.modules, "folder_paths", fake)
    assert _marigold.model_folders() == ["b", "a"]
    assert str(models / "marigold") in fake.folder_names_and_paths["marigold"][0]
