"""The user's path with real model files: full-size SD1.5 checkpoint, depth ControlNet and LoRA in their on-disk
formats (random weights, ``headless/testing/real_format_models.py``), loaded by core CheckpointLoaderSimple /
ControlNetLoader / LoraLoader, running the shipped workflows through the command line in its own process, in fp32
and in bf16.

Sizes and step counts are reduced (128² views, 1 step per stage) so a CPU runs the whole paper pipeline in minutes;
the models, loaders, dtypes and code paths are those of a real run.

bf16 on a CPU: the host computes a bf16 UNet in fp32 (``unet_manual_cast``), but a bf16 VAE runs in bf16, and a CPU
without native bf16 (no AVX512-BF16/AMX: oneDNN is not used) runs bf16 convolutions 100-200x slower than fp32
(Dec 2026, 2 cores: 32 s for one 128-channel 3x3 conv on 4 x 128² images, 0.17 s in fp32). The full-size paper run
with a bf16 VAE then takes hours, so the full-size bf16 VAE runs only on CPUs with native bf16; everywhere the
full-size files run with a bf16 UNet, and the tiny models run the whole paper workflow with a bf16 UNet and VAE.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from comfyui_genesistex.headless.testing import real_format_models as rfm

REPO = Path(__file__).resolve().parents[2]
CACHE = Path(os.environ.get("GTEX_REAL_MODELS_DIR", REPO / ".host" / "real_format_models"))
#: Memory a test may use (the CI machine has 24 GB and runs other jobs beside ours).
RSS_LIMIT_GB = 12.0

#: also on the oldest supported host (scripts/test.sh runs -m every_host there)
pytestmark = [pytest.mark.slow, pytest.mark.every_host]


@pytest.fixture(scope="module")
def installation(plugin_host):
    """The test host's ComfyUI folder with the real-format files in models/checkpoints, controlnet, loras
    (symlinks to the cache, built once in a process of its own); the links are removed afterwards, so other tests
    see the folders as they were."""
    comfy = Path(plugin_host.comfy_path)
    if not rfm.is_built(CACHE):
        proc = subprocess.run([sys.executable, str(Path(rfm.__file__)), "--comfyui", str(comfy), "--out", str(CACHE)],
                              capture_output=True, text=True, timeout=1800)
        assert proc.returncode == 0, proc.stderr[-3000:]
    links = []
    for folder, name in (("checkpoints", rfm.CHECKPOINT), ("controlnet", rfm.CONTROLNET), ("loras", rfm.LORA)):
        d = comfy / "models" / folder
        d.mkdir(parents=True, exist_ok=True)
        link = d / name
        if link.exists() and not link.is_symlink():
            pytest.fail(f"{link} exists and is not our link; refusing to replace it")
        if link.is_symlink():
            link.unlink()
        link.symlink_to(CACHE / name)
        links.append(link)
    yield comfy
    for link in links:
        if link.is_symlink():
            link.unlink()


def native_bf16() -> bool:
    """True where this CPU runs bf16 convolutions natively (oneDNN's bf16 kernels: AVX512-BF16 or AMX)."""
    import torch

    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


# 20 min: the fp32 paper run takes 3.5 min on 2 cores
def _cli(installation, out: Path, workflow: str, *extra: str, timeout: int = 1200, models=None):
    """Run the CLI in a new process (one host per process: precision flags need a fresh one); check its exit code
    and its own peak RSS (``wait4`` reports the child's, not the largest of all children so far)."""
    cmd = [sys.executable, "-m", "comfyui_genesistex", "run", workflow, "--comfyui", str(installation), "--cpu",
           "--quiet", "--mesh", str(REPO.parent / "shared" / "meshes" / "spot.obj"),
           *(models if models is not None else ("--checkpoint", rfm.CHECKPOINT, "--controlnet", rfm.CONTROLNET)),
           "--view-size", "128", "--steps", "2", "--texture-size", "256", "--output", str(out), *extra]
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "stdout.txt", "w+") as so, open(out / "stderr.txt", "w+") as se:
        proc = subprocess.Popen(cmd, stdout=so, stderr=se, text=True)
        deadline = time.monotonic() + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() > deadline:
                proc.kill()
                pytest.fail(f"{' '.join(cmd)} ran over {timeout} s")
            time.sleep(0.5)
        proc.returncode = os.waitstatus_to_exitcode(status)
        so.seek(0)
        se.seek(0)
        stdout, stderr = so.read(), se.read()
    peak_gb = usage.ru_maxrss / 2**20
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{stdout[-2000:]}\n{stderr[-4000:]}"
    assert peak_gb < RSS_LIMIT_GB, f"peak RSS {peak_gb:.1f} GB"
    files = [Path(line) for line in stdout.splitlines() if line.strip() and not line.startswith("note:")]
    return files, types.SimpleNamespace(stdout=stdout, stderr=stderr, peak_gb=peak_gb)


def _texture(files):
    from PIL import Image

    pngs = [f for f in files if f.suffix == ".png" and "_texture" in f.name]
    assert pngs, files
    return np.asarray(Image.open(pngs[0]).convert("RGB")).astype(np.float32) / 255.0


def _check_outputs(files):
    import trimesh

    glbs = [f for f in files if f.suffix == ".glb"]
    assert len(glbs) == 1 and glbs[0].is_file()
    mesh = trimesh.load(glbs[0], force="mesh")
    assert mesh.visual.uv is not None
    tex = _texture(files)
    assert tex.shape == (256, 256, 3)
    # NaN/inf anywhere in the run would come out as flat black (or one colour): the texture must vary
    assert float(tex.std()) > 0.02 and float((tex.max(axis=-1) > 0.02).mean()) > 0.2
    return tex


PRECISIONS = {  # name: (workflow, CLI flags, the UNet and VAE dtypes the host must report)
    # every stage, view and model call of the paper workflow at 1 step per stage (the figures of this test do not
    # depend on the step count; the CI budget does), with the LoRA file on the checkpoint (core LoraLoader, put in
    # by --lora): one process loads the full-size files once for both
    "fp32": ("genesistex_paper_sd15", ("--steps", "1", "--lora", rfm.LORA), ("float32", "float32")),
    # bf16 weights of the full-size files through the stock loaders: the fast preview at 1 step (sampling,
    # decodes, bakes, export). The refiners' bf16 paths run in test_paper_workflow_in_bf16_with_tiny_models (the
    # same code on smaller weights); a full-size paper run in bf16 took 4 min of CI for no other finding. The VAE
    # runs in bf16 too where the CPU has native bf16 (elsewhere a bf16 VAE decode of the full-size files would
    # take hours: see the module docstring).
    "bf16": ("genesistex_fast_preview", ("--bf16-unet", "--steps", "1"), ("bfloat16", None)),
}
#: What core LoraLoader logs for a LoRA key that matched no weight of the model (comfy/lora.py, comfy/sd.py).
LORA_KEY_UNUSED = ("lora key not loaded", "NOT LOADED")


@pytest.mark.parametrize("precision", list(PRECISIONS))
def test_paper_workflow_with_real_format_files(installation, tmp_path, precision):
    workflow, flags, (unet, vae) = PRECISIONS[precision]
    if vae is None:  # the bf16 VAE where this CPU computes it natively
        vae = "bfloat16" if native_bf16() else "float32"
        flags = (*flags, "--bf16-vae") if vae == "bfloat16" else flags
    files, proc = _cli(installation, tmp_path / precision, workflow, *flags)
    _check_outputs(files)
    assert f"device cpu, UNet {unet}, VAE {vae}" in proc.stderr  # the host's own dtype choice
    if "--lora" in flags:  # every key of the kohya-format file found its weight in the full-size UNet
        assert not [line for line in proc.stderr.splitlines() if any(k in line for k in LORA_KEY_UNUSED)]


def test_paper_workflow_in_bf16_with_tiny_models(installation, tmp_path):
    """Every stage of the paper workflow with a bf16 UNet (weights; the host computes in fp32 on a CPU) and a bf16
    VAE (computed in bf16), on the tiny models: the dtypes meet in our patches, the decodes and the bakes."""
    files, proc = _cli(installation, tmp_path / "bf16", "genesistex_paper_sd15", "--bf16-unet", "--bf16-vae",
                       "--steps", "1", models=("--tiny-models",), timeout=900)
    _check_outputs(files)
    assert "device cpu, UNet bfloat16, VAE bfloat16" in proc.stderr


def test_lora_file_changes_the_result(installation):
    """The real-format LoRA (kohya keys, rank 8 on every attention projection) patches the full-size UNet's
    weights through core's own key map: every file key finds its weight and the patched weights differ. (The fp32
    paper run above carries the file through the CLI's --lora and every stage; the patched weights reaching our
    sampler's model calls, composed with Style Consistency's patches, is tested on the tiny models in
    test_style_consistency.py.)"""
    import comfy.lora
    import comfy.model_patcher
    import comfy.supported_models
    import comfy.utils
    import torch
    from safetensors import safe_open

    config = comfy.supported_models.SD15(dict(rfm.SD15_UNET))
    config.unet_config.update({k: rfm.SD15_UNET[k] for k in ("num_heads", "num_head_channels")})
    model = config.get_model({}, "", device="meta")  # the full-size layout, no memory
    patcher = comfy.model_patcher.ModelPatcher(model, load_device=torch.device("cpu"),
                                               offload_device=torch.device("cpu"))
    lora = comfy.utils.load_torch_file(str(installation / "models" / "loras" / rfm.LORA))
    modules = {k.rsplit(".lora_down.weight", 1)[0] for k in lora if k.endswith(".lora_down.weight")}
    key_map = comfy.lora.model_lora_keys_unet(model, {})
    assert modules <= set(key_map)  # every module of the file names a weight of the full-size UNet
    loaded = comfy.lora.load_lora(lora, key_map)
    patched = set(patcher.add_patches(loaded, 1.0))
    # the file names each weight twice (core's LDM-style and diffusers-style names): 16 attention blocks x 8
    assert patched == {key_map[m] for m in modules} and len(patched) == 128

    key = sorted(patched)[0]
    with safe_open(str(installation / "models" / "checkpoints" / rfm.CHECKPOINT), "pt") as f:
        weight = f.get_tensor(f"model.{key}").float()
    calculate = getattr(comfy.lora, "calculate_weight", None)  # v0.3.64; a ModelPatcher method in March 2024
    args = (patcher.patches[key], weight.clone(), key)
    new = calculate(*args) if calculate else patcher.calculate_weight(*args)
    assert new.shape == weight.shape and bool(new.isfinite().all())
    assert float((new - weight).norm() / weight.norm()) > 0.05  # a visible change at strength 1
