"""Full-architecture SD1.5 model files with random weights, in the on-disk formats users download.

- ``gtex_random_sd15.safetensors``: a checkpoint as core CheckpointSave writes it (original LDM keys:
  ``model.diffusion_model.*``, CLIP-L under ``cond_stage_model.*``, the VAE under ``first_stage_model.*``), fp16
  like the common pruned downloads; core CheckpointLoaderSimple detects it as SD1.5.
- ``gtex_random_control_sd15_depth.pth``: a depth ControlNet in the ``control_v11f1p_sd15_depth.pth`` layout
  (``control_model.*`` keys, a pickle of tensors), for core ControlNetLoader.
- ``gtex_random_sd15_lora.safetensors``: a kohya-style LoRA (``lora_unet_*.lora_down/up.weight``, ``alpha``) on the
  UNet's attention projections, for core LoraLoader.
- ``--arch sdxl``: the same three for SDXL base (CLIP-L + CLIP-G, 2816-wide adm), for the GPU benchmark.

Weights are N(0, 1/fan_in) for matrices and kernels, 1 for norm scales and 0 for biases, so activations stay
finite in fp16/bf16 (DESIGN.md §7). Shapes, dtypes, memory and time are those of the real files; only the look of
a texture differs. :func:`build_full_sd15` builds the full-size SD1.5 UNet (and ControlNet) in memory instead, for
the benchmarks that feed it straight into a graph.

Run as a script (the fixture in ``tests/host/test_real_checkpoints.py`` does, in its own process, once per cache
folder)::

    python -m comfyui_genesistex.headless.testing.real_format_models --comfyui .host/comfyui \
        --out .host/real_format_models
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import zlib
from pathlib import Path

#: Bump when the files' contents change; the cache is rebuilt when its stamp differs.
FORMAT_VERSION = 2
STAMP = "gtex_real_format_{arch}.json"
FILES = {
    "sd15": {"checkpoint": "gtex_random_sd15.safetensors", "controlnet": "gtex_random_control_sd15_depth.pth",
             "lora": "gtex_random_sd15_lora.safetensors"},
    "sdxl": {"checkpoint": "gtex_random_sdxl.safetensors", "controlnet": "gtex_random_control_sdxl_depth.pth",
             "lora": "gtex_random_sdxl_lora.safetensors"},
}
CHECKPOINT, CONTROLNET, LORA = (FILES["sd15"][k] for k in ("checkpoint", "controlnet", "lora"))

#: SD1.5's UNet (the v1-inference.yaml config).
SD15_UNET = {
    "use_checkpoint": False, "image_size": 32, "out_channels": 4, "use_spatial_transformer": True,
    "legacy": False, "adm_in_channels": None, "in_channels": 4, "model_channels": 320,
    "num_res_blocks": [2, 2, 2, 2], "transformer_depth": [1, 1, 1, 1, 1, 1, 0, 0], "channel_mult": [1, 2, 4, 4],
    "transformer_depth_middle": 1, "use_linear_in_transformer": False, "context_dim": 768,
    "transformer_depth_output": [1, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0],
    "use_temporal_attention": False, "use_temporal_resblock": False, "num_heads": 8, "num_head_channels": -1,
}
#: SDXL base's UNet.
SDXL_UNET = {
    "use_checkpoint": False, "image_size": 32, "out_channels": 4, "use_spatial_transformer": True,
    "legacy": False, "num_classes": "sequential", "adm_in_channels": 2816, "in_channels": 4, "model_channels": 320,
    "num_res_blocks": [2, 2, 2], "transformer_depth": [0, 0, 2, 2, 10, 10], "channel_mult": [1, 2, 4],
    "transformer_depth_middle": 10, "use_linear_in_transformer": True, "context_dim": 2048,
    "transformer_depth_output": [0, 0, 0, 2, 2, 2, 10, 10, 10], "use_temporal_attention": False,
    "use_temporal_resblock": False, "num_heads": -1, "num_head_channels": 64,
}
#: SD's KL-f8 VAE (SDXL's has the same layout).
SD_VAE = {"double_z": True, "z_channels": 4, "resolution": 256, "in_channels": 3, "out_ch": 3, "ch": 128,
          "ch_mult": [1, 2, 4, 4], "num_res_blocks": 2, "attn_resolutions": [], "dropout": 0.0}
LORA_RANK = 8


def is_built(folder: Path, arch: str = "sd15") -> bool:
    stamp = folder / STAMP.format(arch=arch)
    try:
        ok = json.loads(stamp.read_text()).get("version") == FORMAT_VERSION
    except (OSError, ValueError):
        return False
    return ok and all((folder / f).is_file() for f in FILES[arch].values())


def scaled_init(module, seed: int) -> None:
    """Matrices/kernels N(0, 1/fan_in), 1-D ``weight`` (norm scales) 1, everything else 0; per-name seeds."""
    import torch

    with torch.no_grad():
        for name, p in module.named_parameters():
            if p.ndim >= 2:
                g = torch.Generator().manual_seed((seed * 1_000_003 + zlib.crc32(name.encode())) % (2**63 - 1))
                p.copy_(torch.randn(p.shape, generator=g) * p[0].numel() ** -0.5)
            elif p.ndim == 1 and name.endswith("weight"):
                p.fill_(1.0)
            else:
                p.zero_()


def build(out: Path, arch: str = "sd15") -> None:
    """Write the three files of ``arch`` into ``out`` (a host must be importable: comfy.* on sys.path, CPU
    chosen). Built in fp16 from the start: the SDXL files then need about 8 GB of memory, not 20."""
    import comfy.cldm.cldm
    import comfy.lora
    import comfy.ops
    import comfy.sd1_clip
    import comfy.sdxl_clip
    import comfy.supported_models
    import comfy.utils
    import torch
    from comfy.ldm.models.autoencoder import AutoencoderKL

    if arch not in FILES:
        raise ValueError(f"arch must be one of {sorted(FILES)}, got {arch!r}")
    names = FILES[arch]
    unet = SD15_UNET if arch == "sd15" else SDXL_UNET
    out.mkdir(parents=True, exist_ok=True)
    half = torch.float16
    config = (comfy.supported_models.SD15 if arch == "sd15" else comfy.supported_models.SDXL)(dict(unet))
    config.unet_config.update({k: unet[k] for k in ("num_heads", "num_head_channels")})
    config.set_inference_dtype(half, None)
    with torch.no_grad():
        model = config.get_model({}, "")
        scaled_init(model.diffusion_model, 0)
        clip_cls = comfy.sd1_clip.SD1ClipModel if arch == "sd15" else comfy.sdxl_clip.SDXLClipModel
        clip = clip_cls(device="cpu", dtype=half)
        scaled_init(clip, 1)
        vae = AutoencoderKL(embed_dim=4, ddconfig=dict(SD_VAE))
        scaled_init(vae, 2)
        sd = model.state_dict_for_saving(clip.state_dict(), vae.half().state_dict(), None)
        sd = {k: (v.half() if v.is_floating_point() else v).contiguous() for k, v in sd.items()}
        del clip, vae
        _atomic(out / names["checkpoint"], lambda p, data=sd: comfy.utils.save_torch_file(data, str(p)))
        del sd

        lora = {}
        keys = comfy.lora.model_lora_keys_unet(model, {})
        weights = dict(model.named_parameters())
        g = torch.Generator().manual_seed(3)
        for lora_name, model_key in sorted(keys.items()):
            if not isinstance(model_key, str) or not lora_name.startswith("lora_unet_"):
                continue
            if not any(lora_name.endswith(s) for s in ("_to_q", "_to_k", "_to_v", "_to_out_0")):
                continue
            w = weights[model_key]
            out_f, in_f = w.shape[0], w[0].numel()
            lora[f"{lora_name}.lora_down.weight"] = (torch.randn(LORA_RANK, in_f, generator=g) * in_f ** -0.5).half()
            lora[f"{lora_name}.lora_up.weight"] = (torch.randn(out_f, LORA_RANK, generator=g)
                                                   * 0.5 * LORA_RANK ** -0.5).half()
            lora[f"{lora_name}.alpha"] = torch.tensor(float(LORA_RANK)).half()
        if not lora:
            raise RuntimeError("found no UNet attention projections to put a LoRA on")
        _atomic(out / names["lora"], lambda p, data=lora: comfy.utils.save_torch_file(data, str(p)))
        del model, weights

        cfg = dict(unet)
        cfg.pop("out_channels")
        control = comfy.cldm.cldm.ControlNet(hint_channels=3, operations=comfy.ops.disable_weight_init,
                                             device="cpu", dtype=half, **cfg)
        scaled_init(control, 4)
        csd = {f"control_model.{k}": v.half().contiguous() for k, v in control.state_dict().items()}
        _atomic(out / names["controlnet"], lambda p, data=csd: torch.save(data, str(p)))
    (out / STAMP.format(arch=arch)).write_text(json.dumps({"version": FORMAT_VERSION, "arch": arch,
                                                           "lora_modules": len(lora) // 3}))


def build_full_sd15(control_net: bool = True):
    """A full-size SD1.5-architecture MODEL (and ControlNet, else None) with random weights, in memory, built by the
    tiny-model code with :data:`SD15_UNET` (the host must be started with the tiny models loaded)."""
    tiny = sys.modules[[k for k in sys.modules if k.endswith("GTexTestTinyModels.models")][0]]
    saved = tiny.SD15_UNET, tiny.SD15_HEADS
    tiny.SD15_UNET, tiny.SD15_HEADS = SD15_UNET, {"num_heads": 8, "num_head_channels": -1}
    try:
        return tiny.build_model(0, "sd15"), (tiny.build_controlnet(0, "sd15") if control_net else None)
    finally:
        tiny.SD15_UNET, tiny.SD15_HEADS = saved


def _atomic(path: Path, write) -> None:
    """Write through a temporary file in the same folder: an interrupted build leaves no half file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".part")
    import os

    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--comfyui", required=True, help="ComfyUI folder whose classes build the models")
    ap.add_argument("--out", required=True, help="cache folder")
    ap.add_argument("--arch", choices=sorted(FILES), default="sd15")
    a = ap.parse_args(argv)
    out = Path(a.out).resolve()
    if is_built(out, a.arch):
        return 0
    from comfyui_genesistex.headless.engine import HostOptions, start_host

    start_host(Path(tempfile.mkdtemp(prefix="gtex_real_format_")), Path(a.comfyui), load_plugin=False,
                      load_tiny_models=False, options=HostOptions(cpu=True))
    build(out, a.arch)
    return 0


if __name__ == "__main__":
    sys.exit(main())
