"""Tests of the host harness itself: real graphs on the tiny models.

They pin down what plugin graph tests rely on: a KSampler graph runs and is
deterministic, ControlNetApplyAdvanced takes one hint per batch item, node
outputs can be read back, and broken prompts fail loudly.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from . import harness

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = pytest.mark.every_host


def _hints(n: int = 2, size: int = 64) -> torch.Tensor:
    """``n`` distinct depth-like hints, IMAGE layout [n, H, W, 3] in [0, 1]."""
    ys, xs = torch.meshgrid(torch.linspace(-1, 1, size), torch.linspace(-1, 1, size), indexing="ij")
    maps = [
        (1 - (xs**2 + ys**2).sqrt()).clamp(0, 1),  # a sphere-ish bump
        (xs + 1) / 2,  # a ramp
        (ys + 1) / 2,
        ((xs * 4).floor() % 2).abs(),
    ]
    return torch.stack([maps[i % len(maps)] for i in range(n)]).unsqueeze(-1).repeat(1, 1, 1, 3).contiguous()


def test_host_version_and_core_nodes(host):
    assert host.version.startswith("ComfyUI")
    assert harness.host_version(host.comfy_path) == host.version
    for name in harness.REQUIRED_CORE_NODES + ("GTexTestTinyCheckpoint", "GTexTestTinyControlNet"):
        assert host.has_node(name), name
    # one engine per process: starting again returns it (the workdir of a later call is ignored)
    assert harness.start_host("/nonexistent", host.comfy_path, load_plugin=False, load_tiny_models=False) is host


@pytest.mark.parametrize("arch", ["sd15", "sdxl"])
def test_ksampler_graph(host, arch):
    result = host.run_prompt(harness.tiny_txt2img_prompt(host, arch=arch, filename_prefix=f"ks_{arch}"))
    assert result.success and not result.errors

    image = result.output("decode")
    assert isinstance(image, torch.Tensor)
    assert tuple(image.shape) == (1, 64, 64, 3)
    assert torch.isfinite(image).all()
    assert image.min() >= 0 and image.max() <= 1
    assert image.std() > 0.01, "the tiny models should not produce a flat image"

    latent = result.output("sampler")
    assert tuple(latent["samples"].shape) == (1, 4, 8, 8)
    model, clip, vae = (result.output("ckpt", i) for i in range(3))
    assert type(model).__name__ == "ModelPatcher"
    assert type(clip).__name__ == "CLIP" and type(vae).__name__ == "VAE"
    for name, p in model.model.diffusion_model.named_parameters():
        assert torch.isfinite(p.detach()).all(), name

    # SaveImage wrote the PNG into the host's output folder and reported it.
    images = result.ui_images("save")
    assert len(images) == 1 and images[0]["type"] == "output"
    png = host.output_dir / images[0]["subfolder"] / images[0]["filename"]
    assert png.is_file()
    pixels = np.asarray(Image.open(png).convert("RGB")).astype(np.int16)
    expected = np.clip(255.0 * image[0].numpy(), 0, 255).astype(np.int16)
    assert pixels.shape == (64, 64, 3)
    assert np.abs(pixels - expected).max() <= 1

    # The executor's events reached the stub server; KSampler reported progress.
    events = [m[0] for m in result.messages]
    assert "execution_start" in events and "executing" in events
    assert len(result.progress) >= 2


def test_same_seed_same_image(host):
    prompt = harness.tiny_txt2img_prompt(host)
    first = host.run_prompt(prompt).output("decode")
    again = host.run_prompt(prompt).output("decode")
    assert torch.equal(first, again)

    other_noise = harness.tiny_txt2img_prompt(host, seed=2)
    assert not torch.equal(first, host.run_prompt(other_noise).output("decode"))
    other_model = harness.tiny_txt2img_prompt(host, model_seed=5)
    assert not torch.equal(first, host.run_prompt(other_model).output("decode"))


def test_prompt_dict_is_not_modified(host):
    prompt = harness.tiny_txt2img_prompt(host)
    before = repr(prompt)
    host.run_prompt(prompt)
    assert repr(prompt) == before


def test_controlnet_with_per_item_hints(host):
    hints = _hints(2)
    assert not torch.equal(hints[0], hints[1])
    host.put_value("hints_ab", hints)
    host.put_value("hints_aa", hints[[0, 0]])

    plain = host.run_prompt(harness.tiny_txt2img_prompt(host, batch_size=2)).output("decode")

    def controlled(key: str) -> torch.Tensor:
        prompt = harness.tiny_txt2img_prompt(host, batch_size=2)
        prompt["hint"] = {"class_type": "GTexTestValue", "inputs": {"key": key}}
        harness.add_controlnet(prompt, ["hint", 0])
        result = host.run_prompt(prompt)
        return result.output("decode")

    ab = controlled("hints_ab")
    assert tuple(ab.shape) == (2, 64, 64, 3)
    assert torch.isfinite(ab).all() and ab.min() >= 0 and ab.max() <= 1
    for i in range(2):
        assert (ab[i] - plain[i]).abs().max() > 1e-3, f"ControlNet had no effect on item {i}"

    # Each batch item gets its own hint: same hint and noise for item 0 give
    # the same item 0, a different hint for item 1 changes only item 1.
    aa = controlled("hints_aa")
    assert torch.allclose(aa[0], ab[0], atol=1e-4)
    assert (aa[1] - ab[1]).abs().max() > 1e-3


def test_load_image_from_input_dir(host):
    Image.fromarray((_hints(1)[0].numpy() * 255).astype(np.uint8)).save(host.input_dir / "hint.png")
    prompt = {
        "load": {"class_type": "LoadImage", "inputs": {"image": "hint.png"}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["load", 0]}},
    }
    image = host.run_prompt(prompt).output("load")
    assert tuple(image.shape) == (1, 64, 64, 3)
    assert torch.allclose(image, _hints(1), atol=1 / 255 + 1e-6)


def test_missing_input_is_a_clear_error(host):
    prompt = harness.tiny_txt2img_prompt(host)
    del prompt["sampler"]["inputs"]["seed"]
    with pytest.raises(harness.PromptValidationError) as info:
        host.run_prompt(prompt)
    message = str(info.value)
    assert "sampler" in message and "KSampler" in message and "seed" in message
    assert "sampler" in info.value.node_errors


def test_unknown_node_is_a_clear_error(host):
    prompt = harness.tiny_txt2img_prompt(host)
    prompt["decode"]["class_type"] = "NoSuchNode"
    with pytest.raises(harness.PromptValidationError, match="NoSuchNode"):
        host.run_prompt(prompt)


def test_node_exception_is_reported(host):
    prompt = {
        "value": {"class_type": "GTexTestValue", "inputs": {"key": "never-registered"}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["value", 0]}},
    }
    with pytest.raises(harness.PromptExecutionError, match="never-registered") as info:
        host.run_prompt(prompt)
    result = info.value.result
    assert not result.success
    assert result.errors[0]["node_id"] == "value"
    assert result.errors[0]["node_type"] == "GTexTestValue"
    # check=False returns the failed result instead of raising.
    assert not host.run_prompt(prompt, check=False).success


def test_reused_executor_serves_cached_outputs(host):
    prompt = harness.tiny_txt2img_prompt(host)
    first = host.run_prompt(prompt, fresh_executor=False)
    image = first.output("decode")
    second = host.run_prompt(prompt, fresh_executor=False)
    cached = [d for ev, d, _ in second.messages if ev == "execution_cached"]
    assert cached and "decode" in cached[0]["nodes"]
    assert torch.equal(second.output("decode"), image)


def _write_package(root, body: dict) -> None:
    root.mkdir(parents=True)
    for name, text in body.items():
        (root / name).write_text(text)


def test_custom_node_package_loads_with_relative_imports(host, tmp_path):
    pkg = tmp_path / "gtex_probe_ok"
    _write_package(pkg, {
        "__init__.py": "from .impl import Probe\nNODE_CLASS_MAPPINGS = {'GTexProbeOk': Probe}\n",
        "impl.py": (
            "class Probe:\n"
            "    @classmethod\n"
            "    def INPUT_TYPES(cls):\n"
            "        return {'required': {'x': ('INT', {'default': 1})}}\n"
            "    RETURN_TYPES = ('INT',)\n"
            "    FUNCTION = 'run'\n"
            "    def run(self, x):\n"
            "        return (x * 2,)\n"
        ),
    })
    host.load_custom_node_package(pkg)
    assert host.has_node("GTexProbeOk")
    prompt = {
        "p": {"class_type": "GTexProbeOk", "inputs": {"x": 21}},
        "sink": {"class_type": "GTexTestSink", "inputs": {"value": ["p", 0]}},
    }
    assert host.run_prompt(prompt).output("p") == 42


def test_custom_node_import_failure_raises_with_traceback(host, tmp_path):
    pkg = tmp_path / "gtex_probe_broken"
    _write_package(pkg, {"__init__.py": "raise ImportError('gtex probe: deliberately broken')\n"})
    with pytest.raises(harness.HostLoadError, match="deliberately broken") as info:
        host.load_custom_node_package(pkg)
    assert "Traceback" in str(info.value)
    assert "gtex_probe_broken" not in host.loaded_packages


def test_plugin_loads_as_custom_node(plugin_host):
    assert harness.PLUGIN_DIR_NAME in plugin_host.loaded_packages
    link = plugin_host.custom_nodes_dir / harness.PLUGIN_DIR_NAME
    assert link.is_symlink() and link.resolve() == harness.REPO_ROOT
