"""The FID variant of Inception-V3 (pool3 features, 2048-D) and the loading of its weights from a local file.

Inception weights cannot be downloaded at run time: the user supplies the file the standard FID tools use, the
port of TensorFlow's 2015-12-05 graph:

* ``pt_inception-2015-12-05-6726825d.pth`` (pytorch-fid; torchmetrics loads the same file), or
* ``weights-inception-2015-12-05-6726825d.pth`` (torch-fidelity),

or either converted to ``.safetensors``. Their keys follow torchvision's ``Inception3`` names (``Conv2d_1a_3x3.conv
.weight``, ``Mixed_5b.branch1x1.bn.running_mean``, ..., ``fc.weight`` with 1008 classes); this module builds the
same modules, with the FID graph's differences from torchvision's classifier: average pools that do not count the
padding, and a max pool in the last block's pool branch.

Images go in as (B, H, W, 3) floats in [0, 1] (ComfyUI's IMAGE layout) and are quantised to 8 bits like the
saved PNGs the tools read, resized to 299² and mapped to [-1, 1]. ``resize="tf1"`` (default) resizes like
TensorFlow 1 (torch-fidelity, torchmetrics); ``"bilinear"`` like pytorch-fid. The distances themselves are in
:mod:`gtex_core.evaluation.metrics`.
"""

from __future__ import annotations

import os

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..errors import GTexError
from .metrics import MetricError

WEIGHT_FILE_NAMES = ("pt_inception-2015-12-05-6726825d.pth", "weights-inception-2015-12-05-6726825d.pth")
ENV_WEIGHTS = "GTEX_INCEPTION_WEIGHTS"
FEATURE_DIM = 2048
INPUT_SIZE = 299
RESIZE_MODES = ("tf1", "bilinear")


class InceptionWeightsError(GTexError, FileNotFoundError):
    """The Inception weights file is missing or is not the FID Inception; the message says what to provide."""


class _Conv(nn.Module):
    def __init__(self, cin: int, cout: int, kernel, stride=1, padding=0):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(cout, eps=0.001)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


def _avg3(x):
    return F.avg_pool2d(x, 3, stride=1, padding=1, count_include_pad=False)


class _BlockA(nn.Module):  # Mixed_5b..5d: 35x35
    def __init__(self, cin: int, pool_features: int):
        super().__init__()
        self.branch1x1 = _Conv(cin, 64, 1)
        self.branch5x5_1 = _Conv(cin, 48, 1)
        self.branch5x5_2 = _Conv(48, 64, 5, padding=2)
        self.branch3x3dbl_1 = _Conv(cin, 64, 1)
        self.branch3x3dbl_2 = _Conv(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = _Conv(96, 96, 3, padding=1)
        self.branch_pool = _Conv(cin, pool_features, 1)

    def forward(self, x):
        return torch.cat([
            self.branch1x1(x),
            self.branch5x5_2(self.branch5x5_1(x)),
            self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x))),
            self.branch_pool(_avg3(x)),
        ], 1)


class _BlockB(nn.Module):  # Mixed_6a: 35 -> 17
    def __init__(self, cin: int):
        super().__init__()
        self.branch3x3 = _Conv(cin, 384, 3, stride=2)
        self.branch3x3dbl_1 = _Conv(cin, 64, 1)
        self.branch3x3dbl_2 = _Conv(64, 96, 3, padding=1)
        self.branch3x3dbl_3 = _Conv(96, 96, 3, stride=2)

    def forward(self, x):
        return torch.cat([
            self.branch3x3(x),
            self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x))),
            F.max_pool2d(x, 3, stride=2),
        ], 1)


class _BlockC(nn.Module):  # Mixed_6b..6e: 17x17, factorised 7x7
    def __init__(self, cin: int, c7: int):
        super().__init__()
        self.branch1x1 = _Conv(cin, 192, 1)
        self.branch7x7_1 = _Conv(cin, c7, 1)
        self.branch7x7_2 = _Conv(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7_3 = _Conv(c7, 192, (7, 1), padding=(3, 0))
        self.branch7x7dbl_1 = _Conv(cin, c7, 1)
        self.branch7x7dbl_2 = _Conv(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_3 = _Conv(c7, c7, (1, 7), padding=(0, 3))
        self.branch7x7dbl_4 = _Conv(c7, c7, (7, 1), padding=(3, 0))
        self.branch7x7dbl_5 = _Conv(c7, 192, (1, 7), padding=(0, 3))
        self.branch_pool = _Conv(cin, 192, 1)

    def forward(self, x):
        dbl = x
        for i in range(1, 6):
            dbl = getattr(self, f"branch7x7dbl_{i}")(dbl)
        return torch.cat([
            self.branch1x1(x),
            self.branch7x7_3(self.branch7x7_2(self.branch7x7_1(x))),
            dbl,
            self.branch_pool(_avg3(x)),
        ], 1)


class _BlockD(nn.Module):  # Mixed_7a: 17 -> 8
    def __init__(self, cin: int):
        super().__init__()
        self.branch3x3_1 = _Conv(cin, 192, 1)
        self.branch3x3_2 = _Conv(192, 320, 3, stride=2)
        self.branch7x7x3_1 = _Conv(cin, 192, 1)
        self.branch7x7x3_2 = _Conv(192, 192, (1, 7), padding=(0, 3))
        self.branch7x7x3_3 = _Conv(192, 192, (7, 1), padding=(3, 0))
        self.branch7x7x3_4 = _Conv(192, 192, 3, stride=2)

    def forward(self, x):
        b7 = self.branch7x7x3_4(self.branch7x7x3_3(self.branch7x7x3_2(self.branch7x7x3_1(x))))
        return torch.cat([self.branch3x3_2(self.branch3x3_1(x)), b7, F.max_pool2d(x, 3, stride=2)], 1)


class _BlockE(nn.Module):  # Mixed_7b, 7c: 8x8, expanded filter bank
    def __init__(self, cin: int, max_pool_branch: bool):
        super().__init__()
        self.max_pool_branch = max_pool_branch
        self.branch1x1 = _Conv(cin, 320, 1)
        self.branch3x3_1 = _Conv(cin, 384, 1)
        self.branch3x3_2a = _Conv(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3_2b = _Conv(384, 384, (3, 1), padding=(1, 0))
        self.branch3x3dbl_1 = _Conv(cin, 448, 1)
        self.branch3x3dbl_2 = _Conv(448, 384, 3, padding=1)
        self.branch3x3dbl_3a = _Conv(384, 384, (1, 3), padding=(0, 1))
        self.branch3x3dbl_3b = _Conv(384, 384, (3, 1), padding=(1, 0))
        self.branch_pool = _Conv(cin, 192, 1)

    def forward(self, x):
        b3 = self.branch3x3_1(x)
        d = self.branch3x3dbl_2(self.branch3x3dbl_1(x))
        # The FID graph's last block pools its pool branch with a max pool (a quirk of the TF graph, kept).
        pooled = F.max_pool2d(x, 3, stride=1, padding=1) if self.max_pool_branch else _avg3(x)
        return torch.cat([
            self.branch1x1(x),
            self.branch3x3_2a(b3), self.branch3x3_2b(b3),
            self.branch3x3dbl_3a(d), self.branch3x3dbl_3b(d),
            self.branch_pool(pooled),
        ], 1)


class FIDInceptionV3(nn.Module):
    """Inception-V3 as used for FID/KID. ``forward`` takes (B, 3, 299, 299) in [-1, 1] and returns (B, 2048)
    pool3 features; ``fc`` (1008 classes) is kept so the published weights load strictly."""

    def __init__(self):
        super().__init__()
        self.Conv2d_1a_3x3 = _Conv(3, 32, 3, stride=2)
        self.Conv2d_2a_3x3 = _Conv(32, 32, 3)
        self.Conv2d_2b_3x3 = _Conv(32, 64, 3, padding=1)
        self.Conv2d_3b_1x1 = _Conv(64, 80, 1)
        self.Conv2d_4a_3x3 = _Conv(80, 192, 3)
        self.Mixed_5b = _BlockA(192, 32)
        self.Mixed_5c = _BlockA(256, 64)
        self.Mixed_5d = _BlockA(288, 64)
        self.Mixed_6a = _BlockB(288)
        self.Mixed_6b = _BlockC(768, 128)
        self.Mixed_6c = _BlockC(768, 160)
        self.Mixed_6d = _BlockC(768, 160)
        self.Mixed_6e = _BlockC(768, 192)
        self.Mixed_7a = _BlockD(768)
        self.Mixed_7b = _BlockE(1280, max_pool_branch=False)
        self.Mixed_7c = _BlockE(2048, max_pool_branch=True)
        self.fc = nn.Linear(FEATURE_DIM, 1008)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.Conv2d_2b_3x3(self.Conv2d_2a_3x3(self.Conv2d_1a_3x3(x)))
        x = F.max_pool2d(x, 3, stride=2)
        x = self.Conv2d_4a_3x3(self.Conv2d_3b_1x1(x))
        x = F.max_pool2d(x, 3, stride=2)
        for name in ("Mixed_5b", "Mixed_5c", "Mixed_5d", "Mixed_6a", "Mixed_6b", "Mixed_6c", "Mixed_6d", "Mixed_6e",
                     "Mixed_7a", "Mixed_7b", "Mixed_7c"):
            x = getattr(self, name)(x)
        return x.mean(dim=(2, 3))


def random_inception(seed: int = 0) -> FIDInceptionV3:
    """The architecture with random weights that keep activations at unit scale (He-normal convolutions,
    identity batch norms): for tests and timing, never for reported numbers."""
    gen = torch.Generator().manual_seed(int(seed))
    model = FIDInceptionV3()
    with torch.no_grad():
        for mod in model.modules():
            if isinstance(mod, nn.Conv2d):
                fan_in = mod.in_channels * mod.kernel_size[0] * mod.kernel_size[1]
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=gen) * (2.0 / fan_in) ** 0.5)
            elif isinstance(mod, nn.Linear):
                mod.weight.copy_(torch.randn(mod.weight.shape, generator=gen) / mod.in_features ** 0.5)
                mod.bias.zero_()
    return model.eval()


def find_weights(path: str | None = None) -> str:
    """The weights file: ``path``, else ``$GTEX_INCEPTION_WEIGHTS``. Raises :class:`InceptionWeightsError` naming
    what is missing and where to get it."""
    given = path or os.environ.get(ENV_WEIGHTS)
    how = (f"FID/KID need the Inception-V3 FID weights, which are not downloaded at run time. Download "
           f"{WEIGHT_FILE_NAMES[0]} (pytorch-fid's release 'fid_weights') or {WEIGHT_FILE_NAMES[1]} "
           f"(torch-fidelity's release v0.2.0) on a machine with internet access and pass it with "
           f"--inception-weights FILE or ${ENV_WEIGHTS}.")
    if not given:
        raise InceptionWeightsError(f"no Inception weights given. {how}")
    given = os.path.expanduser(given)
    if not os.path.isfile(given):
        raise InceptionWeightsError(f"Inception weights file not found: {given}. {how}")
    return given


def _read_state_dict(path: str) -> dict:
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a pickle with code, a truncated file, not a torch file at all
        raise InceptionWeightsError(f"{path} is not a readable PyTorch weights file ({type(exc).__name__}: {exc}); "
                                    f"expected {WEIGHT_FILE_NAMES[0]} or {WEIGHT_FILE_NAMES[1]}") from None
    if isinstance(data, dict) and isinstance(data.get("state_dict"), dict):
        data = data["state_dict"]
    if not isinstance(data, dict):
        raise InceptionWeightsError(f"{path} holds a {type(data).__name__}, not a state dict of Inception weights")
    return data


def load_inception(path: str | None = None, device=None) -> FIDInceptionV3:
    """Build :class:`FIDInceptionV3` and load the weights file strictly (every key, every shape)."""
    path = find_weights(path)
    state = _read_state_dict(path)
    model = FIDInceptionV3()
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(k for k in set(state) - set(expected) if not k.endswith("num_batches_tracked"))
    wrong = sorted(k for k in set(expected) & set(state) if tuple(state[k].shape) != tuple(expected[k].shape))
    if missing or unexpected or wrong:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys (e.g. {unexpected[:3]})")
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} keys with other shapes (e.g. {k}: file {tuple(state[k].shape)}, "
                         f"expected {tuple(expected[k].shape)})")
        raise InceptionWeightsError(
            f"{path} is not the FID Inception-V3 (2015-12-05 graph, 1008 classes): {'; '.join(parts)}. Provide "
            f"{WEIGHT_FILE_NAMES[0]} or {WEIGHT_FILE_NAMES[1]}.")
    model.load_state_dict({k: state[k] for k in expected}, strict=True)
    return model.eval().to(device or "cpu")


def _resize_tf1(x: torch.Tensor, size: int) -> torch.Tensor:
    """Bilinear resize as TensorFlow 1's ``resize_bilinear`` (align_corners=False, no half-pixel offset):
    output pixel i samples input coordinate i * in / out."""
    def axis(n_in: int, device):
        src = torch.arange(size, device=device, dtype=torch.float64) * (n_in / size)
        lo = src.floor().long().clamp(0, n_in - 1)
        hi = (lo + 1).clamp(max=n_in - 1)
        return lo, hi, (src - lo).to(x.dtype)

    h, w = x.shape[-2:]
    y0, y1, fy = axis(h, x.device)
    x0, x1, fx = axis(w, x.device)
    rows = x[:, :, y0] * (1 - fy)[:, None] + x[:, :, y1] * fy[:, None]
    return rows[..., x0] * (1 - fx) + rows[..., x1] * fx


def preprocess(images: torch.Tensor, resize: str = "tf1") -> torch.Tensor:
    """(B, H, W, 3) in [0, 1] -> (B, 3, 299, 299) network input in [-1, 1]."""
    if images.ndim != 4 or images.shape[-1] != 3:
        raise MetricError(f"images must have shape (B, H, W, 3), got {tuple(images.shape)}")
    if resize not in RESIZE_MODES:
        raise MetricError(f"resize must be one of {RESIZE_MODES}, got '{resize}'")
    x = (images.clamp(0, 1) * 255).round().permute(0, 3, 1, 2).float()
    if tuple(x.shape[-2:]) != (INPUT_SIZE, INPUT_SIZE):
        if resize == "tf1":
            x = _resize_tf1(x, INPUT_SIZE)
        else:
            x = F.interpolate(x, size=(INPUT_SIZE, INPUT_SIZE), mode="bilinear", align_corners=False)
    return (x - 128.0) / 128.0


@torch.no_grad()
def extract_features(model: nn.Module, images: torch.Tensor, batch_size: int = 16, resize: str = "tf1",
                     on_batch=None) -> torch.Tensor:
    """(B, H, W, 3) images in [0, 1] -> (B, 2048) float64 features, in batches of ``batch_size``."""
    device = next(model.parameters()).device
    out = []
    for start in range(0, images.shape[0], batch_size):
        chunk = preprocess(images[start:start + batch_size], resize).to(device)
        out.append(model(chunk).double().cpu())
        if on_batch is not None:
            on_batch(min(start + batch_size, images.shape[0]), images.shape[0])
    return torch.cat(out) if out else torch.zeros((0, FEATURE_DIM), dtype=torch.float64)
