"""Raw predictions of Marigold's models read as material channels: the IID models' intrinsic decomposition, the
normals model's per-view normals.

Marigold's intrinsics pipeline predicts T targets per image, image by image ((N * T, 3, H, W) in [0, 1]), and
says what each holds in its ``target_properties``: ``target_names`` in order, and per target a
``prediction_space`` ("srgb", "linear", or "stack": one single-channel sub-target per channel, named by
``sub_target_names``) and ``up_to_scale`` (known only up to a factor). The appearance model gives albedo (sRGB)
and material = (roughness, metallicity, -) in linear; the lighting model gives albedo, shading and residual in
linear, up to scale. :func:`split_targets` reads the raw predictions (not the pipeline's visualisations, which
apply a display gamma and colour maps) into colour images in sRGB (as ComfyUI's IMAGE holds colours) and data
channels left as they are.
"""

from __future__ import annotations

import torch

from ..errors import GTexError
from .channels import linear_to_srgb

#: Single-channel data targets: never colour-managed.
DATA_TARGETS = ("roughness", "metallicity")


class IntrinsicsError(GTexError):
    """Predictions or target properties that do not fit together; the message names them."""


def split_targets(prediction: torch.Tensor, properties: dict, images: int) -> dict[str, torch.Tensor]:
    """Per target name, the (N, H, W, 3) colour images (sRGB) or (N, H, W) data channels of N images.

    Args:
        prediction: (N * T, 3, H, W) in [0, 1], image by image (the pipeline's ``output_type="pt"``).
        properties: the pipeline's ``target_properties``.
        images: N.
    Raises:
        IntrinsicsError: no ``target_names``, or a prediction whose count is not N x T.
    """
    names = list(properties.get("target_names") or [])
    if not names:
        raise IntrinsicsError("the model's target_properties name no targets (target_names); it is not an "
                              "intrinsics model")
    if prediction.ndim != 4 or prediction.shape[0] != images * len(names) or prediction.shape[1] != 3:
        raise IntrinsicsError(f"{tuple(prediction.shape)} predictions for {images} image(s) of {len(names)} "
                              f"target(s) {names}; expected ({images * len(names)}, 3, H, W)")
    per = prediction.float().reshape(images, len(names), 3, *prediction.shape[2:]).permute(0, 1, 3, 4, 2)
    out: dict[str, torch.Tensor] = {}
    for k, name in enumerate(names):
        spec = properties.get(name) or {}
        values = per[:, k]  # (N, H, W, 3)
        space = spec.get("prediction_space", "srgb")
        if space == "stack":
            for c, sub in enumerate(list(spec.get("sub_target_names") or [])[:3]):
                if sub is not None:
                    out[str(sub)] = _scaled(values[..., c], properties.get(sub) or {})
            continue
        values = _scaled(values, spec)
        out[name] = linear_to_srgb(values) if space == "linear" and name not in DATA_TARGETS else values.clamp(0, 1)
    return out


def _scaled(values: torch.Tensor, spec: dict) -> torch.Tensor:
    """A target known up to scale divided by its per-image maximum (as the model's authors show it)."""
    if not spec.get("up_to_scale"):
        return values.clamp(0, 1)
    peak = values.flatten(1).max(dim=1).values.clamp_min(1e-6)
    return (values / peak.reshape(-1, *([1] * (values.ndim - 1)))).clamp(0, 1)


def camera_normals(prediction: torch.Tensor, images: int) -> torch.Tensor:
    """A normals model's raw predictions as per-view normal images: (N, 3, H, W) in [-1, 1] in each camera's frame
    (x right, y up, z towards the camera, Marigold's convention) -> (N, H, W, 3) unit normals encoded as
    0.5 + 0.5 n (what Bake Views' ``normal_camera`` reads). A prediction of (nearly) zero length faces the camera.

    Raises:
        IntrinsicsError: a prediction that is not N three-channel images.
    """
    if prediction.ndim != 4 or prediction.shape[0] != images or prediction.shape[1] != 3:
        raise IntrinsicsError(f"{tuple(prediction.shape)} normal predictions for {images} image(s); expected "
                              f"({images}, 3, H, W)")
    n = prediction.float().permute(0, 2, 3, 1)
    length = n.norm(dim=-1, keepdim=True)
    facing = torch.tensor([0.0, 0.0, 1.0]).expand_as(n)
    n = torch.where(length > 1e-6, n / length.clamp_min(1e-6), facing)
    return (n * 0.5 + 0.5).clamp(0, 1).contiguous()
