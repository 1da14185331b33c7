"""Device and precision options (``HostOptions`` and the CLI flags that make them) and the run overrides."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from comfyui_genesistex import cli
from comfyui_genesistex.headless.engine import options
from comfyui_genesistex.headless.errors import HarnessError, WorkflowError
from comfyui_genesistex.headless.workflows import overrides

WORKFLOWS = Path(__file__).resolve().parents[2] / "workflows"


class TestHostOptions:
    def test_default_leaves_every_choice_to_comfyui(self):
        assert options.HostOptions().host_flags() == {"cpu": False}

    def test_flags(self):
        flags = options.HostOptions(unet_precision="bf16", vae_precision="fp16", vram="lowvram",
                                   cuda_device=1).host_flags()
        assert flags == {"cpu": False, "bf16_unet": True, "fp16_vae": True, "lowvram": True, "cuda_device": 1}

    @pytest.mark.parametrize("kwargs, match", [({"unet_precision": "fp12"}, "unet_precision 'fp12'"),
                                               ({"vram": "tiny"}, "vram 'tiny'"),
                                               ({"cpu": True, "cuda_device": 0}, "exclude each other"),
                                               ({"threads": -1}, "threads")])
    def test_bad_choices_are_named(self, kwargs, match):
        with pytest.raises(HarnessError, match=match):
            options.HostOptions(**kwargs).host_flags()


class TestCliFlags:
    def parse(self, *argv):
        return cli.host_options(cli.build_parser().parse_args(["run", "x", *argv]))

    def test_default_is_comfyuis_choice(self):
        assert self.parse() == options.HostOptions()

    def test_precision_and_device_flags(self):
        opts = self.parse("--bf16-unet", "--fp32-vae", "--novram", "--cuda-device", "2", "--threads", "3")
        assert opts == options.HostOptions(unet_precision="bf16", vae_precision="fp32", vram="novram",
                                          cuda_device=2, threads=3)
        assert self.parse("--cpu", "--cpu-vae") == options.HostOptions(cpu=True, vae_precision="cpu")

    def test_two_unet_precisions_are_refused(self, capsys):
        with pytest.raises(SystemExit):
            self.parse("--fp16-unet", "--bf16-unet")
        assert "not allowed with argument" in capsys.readouterr().err

    def test_every_subcommand_that_runs_models_has_them(self):
        for cmd in (["run", "x"], ["batch", "x"], ["demo"], ["report", "items.csv", "--output", "o"]):
            args = cli.build_parser().parse_args([*cmd, "--cpu", "--bf16-vae"])
            assert cli.host_options(args) == options.HostOptions(cpu=True, vae_precision="bf16")


class TestRunOverrides:
    @pytest.fixture
    def paper(self):
        return json.loads((WORKFLOWS / "api" / "genesistex_paper_sd15.api.json").read_text())

    def test_sizes_and_steps(self, paper):
        out = overrides.apply_overrides(paper, overrides.Overrides(steps=3, view_size=128, texture_size=256))
        kinds = {}
        for n in out.values():
            kinds.setdefault(n["class_type"], []).append(n["inputs"])
        assert [i["steps"] for c in overrides.STEP_NODES for i in kinds[c]] == [3, 3, 3]
        assert len(kinds["GTexCameraSet"]) == 3
        assert all(i["width"] == i["height"] == 128 for i in kinds["GTexCameraSet"])
        assert kinds["GTexUVUnwrap"][0]["texture_size"] == kinds["GTexTextureSpaceSampler"][0]["texture_size"] == 256
        assert paper != out  # the input prompt is not changed
        assert json.loads((WORKFLOWS / "api" / "genesistex_paper_sd15.api.json").read_text()) == paper

    def test_bad_size(self, paper):
        with pytest.raises(WorkflowError, match="--view-size must be a positive number"):
            overrides.apply_overrides(paper, overrides.Overrides(view_size=0))

    def test_lora_is_put_between_the_checkpoint_and_its_users(self, paper):
        out = overrides.apply_overrides(paper, overrides.Overrides(lora="my.safetensors", lora_strength=0.7))
        ckpt = next(k for k, n in out.items() if n["class_type"] == "CheckpointLoaderSimple")
        lora = next(k for k, n in out.items() if n["class_type"] == "LoraLoader")
        assert out[lora]["inputs"] == {"model": [ckpt, 0], "clip": [ckpt, 1], "lora_name": "my.safetensors",
                                       "strength_model": 0.7, "strength_clip": 0.7}
        users = [(k, v) for k, n in out.items() if k != lora for v in n["inputs"].values()
                 if isinstance(v, list) and len(v) == 2 and str(v[0]) == ckpt]
        assert all(v[1] == 2 for _, v in users)  # only the VAE still comes straight from the checkpoint
        assert ("loras", "my.safetensors") in {(f, name) for _, f, name in overrides.model_files_needed(out)}


def test_comfyuis_own_fp8_spelling_is_accepted():
    args = cli.build_parser().parse_args(["run", "x", "--fp8_e4m3fn-unet"])
    assert cli.host_options(args).unet_precision == "fp8_e4m3fn"
    args = cli.build_parser().parse_args(["run", "x", "--fp8-e5m2-unet"])
    assert cli.host_options(args).unet_precision == "fp8_e5m2"
