"""Tiny random-weight Marigold pipelines in diffusers' folder layout, for tests (nothing downloaded).

Built from diffusers' and transformers' own classes at a fraction of the real size (a two-level UNet of 8/16
channels, a two-level VAE, a one-layer CLIP text encoder with a 64-token vocabulary), with the target properties
of Marigold's appearance model (albedo in sRGB; material = roughness, metallicity, - in linear) or its lighting
model (albedo, shading, residual in linear, up to scale), or as Marigold's normals pipeline. Weight values do not
change shapes, dtypes or the pipeline's code path, so everything but the look can be tested.

    python -m comfyui_genesistex.headless.testing.tiny_marigold OUT_FOLDER [appearance|lighting|normals]
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

APPEARANCE = {"target_names": ["albedo", "material"], "albedo": {"prediction_space": "srgb"},
              "material": {"prediction_space": "stack", "sub_target_names": ["roughness", "metallicity", None]},
              "roughness": {"prediction_space": "linear"}, "metallicity": {"prediction_space": "linear"}}
LIGHTING = {"target_names": ["albedo", "shading", "residual"],
            "albedo": {"prediction_space": "linear", "up_to_scale": False},
            "shading": {"prediction_space": "linear", "up_to_scale": True},
            "residual": {"prediction_space": "linear", "up_to_scale": True}}


KINDS = ("appearance", "lighting", "normals")


def write_tiny_marigold(folder, kind: str = "appearance", seed: int = 0, real_scale: bool = False) -> Path:
    """The pipeline of ``kind`` (:data:`KINDS`) saved under ``folder`` (created); returns it. ``real_scale``: a
    four-level VAE (latents 1/8 of the image, as the real models') and the real models' defaults (4 steps at
    768 px), so the model work it counts is the real one's; else two levels (1/2) and 2 steps at 64 px."""
    import torch
    from diffusers import (
        AutoencoderKL,
        DDIMScheduler,
        MarigoldIntrinsicsPipeline,
        MarigoldNormalsPipeline,
        UNet2DConditionModel,
    )
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    props = {"appearance": APPEARANCE, "lighting": LIGHTING}.get(kind)
    targets = len(props["target_names"]) if props else 1
    torch.manual_seed(seed)
    unet = UNet2DConditionModel(sample_size=8, in_channels=4 * (1 + targets), out_channels=4 * targets,
                                layers_per_block=1, block_out_channels=(8, 16),
                                down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"),
                                up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"), cross_attention_dim=16,
                                attention_head_dim=4, norm_num_groups=4)
    levels = 4 if real_scale else 2
    vae = AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4,
                        block_out_channels=(8, 16, 16, 16)[:levels], down_block_types=("DownEncoderBlock2D",) * levels,
                        up_block_types=("UpDecoderBlock2D",) * levels, norm_num_groups=4, layers_per_block=1)
    text = CLIPTextModel(CLIPTextConfig(hidden_size=16, intermediate_size=32, num_attention_heads=2,
                                        num_hidden_layers=1, vocab_size=64, max_position_embeddings=77,
                                        projection_dim=16))
    letters = "abcdefghijklmnopqrstuvwxyz"
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1, **{c + "</w>": 2 + i for i, c in enumerate(letters)},
             **{c: 28 + i for i, c in enumerate(letters)}}
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "vocab.json").write_text(json.dumps(vocab))
        (Path(tmp) / "merges.txt").write_text("#version: 0.2\n")
        tokenizer = CLIPTokenizer(str(Path(tmp) / "vocab.json"), str(Path(tmp) / "merges.txt"), model_max_length=77)
    parts = {"unet": unet, "vae": vae, "scheduler": DDIMScheduler(), "text_encoder": text, "tokenizer": tokenizer,
             "default_denoising_steps": 4 if real_scale else 2,
             "default_processing_resolution": 768 if real_scale else 64}
    if props is None:
        pipe = MarigoldNormalsPipeline(prediction_type="normals", **parts)
    else:
        pipe = MarigoldIntrinsicsPipeline(prediction_type="intrinsics", target_properties=props, **parts)
    out = Path(folder)
    pipe.save_pretrained(str(out))
    return out


if __name__ == "__main__":
    args = sys.argv[1:]
    print(write_tiny_marigold(args[0], *args[1:2]))
