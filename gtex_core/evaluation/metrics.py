"""Image metrics: masked reconstruction quality (PSNR, SSIM) and the set distances FID and KID (paper Sec. 4.3).

:func:`psnr` and :func:`ssim` compare channel-last (..., H, W, 3) images in [0, 1] on the pixels of a mask (the
foreground of renders, the chart texels of a texture). :func:`fid` and :func:`kid` compare two (N, D) feature sets
(from :mod:`gtex_core.evaluation.inception` or any extractor) and follow the definitions torch-fidelity and
torchmetrics use, so numbers computed with the same Inception weights are comparable:
FID = ||mu_a - mu_b||² + tr(S_a + S_b - 2 (S_a S_b)^½) with unbiased (N - 1) covariances; KID = unbiased MMD² with
the polynomial kernel k(x, y) = (x·y / d + 1)³, averaged over random subsets. Inputs they cannot compare raise
:class:`MetricError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..errors import GTexError
from ..support import grid as ggrid


class MetricError(GTexError):
    """Images or feature sets that cannot be compared; the message says what was wrong."""


# ----------------------------------------------------------------------------------------------------------------
# Reconstruction (PSNR, SSIM)


def _pair_check(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None):
    if a.shape != b.shape or a.shape[-1] != 3:
        raise MetricError(f"images must have the same (..., H, W, 3) shape, got {tuple(a.shape)} and "
                          f"{tuple(b.shape)}")
    if mask is not None and tuple(mask.shape) != tuple(a.shape[:-1]):
        raise MetricError(f"mask must have shape {tuple(a.shape[:-1])}, got {tuple(mask.shape)}")


def psnr(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None) -> float:
    """PSNR in dB (peak 1) over the masked pixels of (..., H, W, 3) images; inf when identical."""
    _pair_check(a, b, mask)
    d = (a.float() - b.float()) ** 2
    mse = float(d[mask.bool()].mean()) if mask is not None else float(d.mean())
    return float("inf") if mse == 0 else 10 * math.log10(1.0 / mse)


def ssim(a: torch.Tensor, b: torch.Tensor, mask: torch.Tensor | None = None, window: int = 11) -> float:
    """Mean SSIM (Gaussian window 11, sigma 1.5, K1 0.01, K2 0.03, peak 1) over masked pixels of (H, W, 3) or
    (B, H, W, 3) images. The mask is eroded by the window radius, so windows that straddle its edge (background,
    unpainted texels) do not count."""
    import kornia

    _pair_check(a, b, mask)
    x = (a if a.ndim == 4 else a[None]).permute(0, 3, 1, 2).float()
    y = (b if b.ndim == 4 else b[None]).permute(0, 3, 1, 2).float()
    smap = kornia.metrics.ssim(x, y, window, max_val=1.0, padding="same").mean(1)  # (B, H, W)
    if mask is None:
        return float(smap.mean())
    m = (mask if mask.ndim == 3 else mask[None]) > 0.5
    inner = ggrid.erode(m, window // 2)  # windows wholly inside the mask
    if not bool(inner.any()):
        inner = m
    return float(smap[inner].mean())


# ----------------------------------------------------------------------------------------------------------------
# Set distances (FID, KID)


def _check_features(features: torch.Tensor, name: str, min_count: int = 2) -> torch.Tensor:
    if not isinstance(features, torch.Tensor) or features.ndim != 2:
        shape = tuple(features.shape) if isinstance(features, torch.Tensor) else type(features).__name__
        raise MetricError(f"{name} must be a (N, D) feature tensor, got {shape}")
    if features.shape[0] < min_count:
        raise MetricError(f"{name} has {features.shape[0]} feature vectors; at least {min_count} are needed")
    if not bool(torch.isfinite(features).all()):
        raise MetricError(f"{name} contains NaN or infinite features")
    return features.double()


def _check_pair(a: torch.Tensor, b: torch.Tensor, min_count: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    a = _check_features(a, "features_a", min_count)
    b = _check_features(b, "features_b", min_count)
    if a.shape[1] != b.shape[1]:
        raise MetricError(f"the feature sets have different dimensions: {a.shape[1]} vs {b.shape[1]} (extract both "
                          "with the same network and layer)")
    return a, b


@dataclass(frozen=True)
class FeatureStatistics:
    """Mean (D,) and unbiased covariance (D, D) of a feature set, float64."""

    mean: torch.Tensor
    cov: torch.Tensor
    count: int


def feature_statistics(features: torch.Tensor) -> FeatureStatistics:
    """(N, D) features -> :class:`FeatureStatistics` (covariance normalised by N - 1)."""
    f = _check_features(features, "features")
    mean = f.mean(0)
    centred = f - mean
    return FeatureStatistics(mean, centred.T @ centred / (f.shape[0] - 1), int(f.shape[0]))


def _sqrtm_psd(m: torch.Tensor) -> torch.Tensor:
    vals, vecs = torch.linalg.eigh((m + m.T) / 2)
    return (vecs * vals.clamp_min(0).sqrt()) @ vecs.T


def trace_sqrt_product(cov_a: torch.Tensor, cov_b: torch.Tensor) -> float:
    """tr((S_a S_b)^½) for symmetric PSD S_a, S_b.

    S_a S_b is similar to S_a^½ S_b S_a^½, which is symmetric PSD: its eigenvalues are real and >= 0, so the trace
    is the sum of their square roots (no complex matrix square root, stable for rank-deficient covariances, which
    are the rule with fewer images than the 2048 feature dimensions)."""
    root = _sqrtm_psd(cov_a.double())
    inner = root @ cov_b.double() @ root
    vals = torch.linalg.eigvalsh((inner + inner.T) / 2)
    return float(vals.clamp_min(0).sqrt().sum())


def frechet_distance(a: FeatureStatistics, b: FeatureStatistics) -> float:
    """Fréchet distance between the Gaussians N(mu_a, S_a) and N(mu_b, S_b)."""
    if a.mean.shape != b.mean.shape:
        raise MetricError(f"statistics of different dimensions: {tuple(a.mean.shape)} vs {tuple(b.mean.shape)}")
    diff = float(((a.mean - b.mean) ** 2).sum())
    tr = float(torch.trace(a.cov) + torch.trace(b.cov)) - 2.0 * trace_sqrt_product(a.cov, b.cov)
    return diff + max(tr, 0.0)


def fid(features_a: torch.Tensor, features_b: torch.Tensor) -> float:
    """FID between two (N, D) feature sets (N may differ between the sets)."""
    a, b = _check_pair(features_a, features_b)
    return frechet_distance(feature_statistics(a), feature_statistics(b))


def polynomial_kernel(x: torch.Tensor, y: torch.Tensor, degree: int = 3, gamma: float | None = None,
                      coef0: float = 1.0) -> torch.Tensor:
    """(x·y * gamma + coef0) ** degree for (N, D) x (M, D) -> (N, M); gamma defaults to 1 / D."""
    g = 1.0 / x.shape[1] if gamma is None else gamma
    return (x @ y.T * g + coef0) ** degree


def mmd2_unbiased(x: torch.Tensor, y: torch.Tensor, **kernel) -> float:
    """Unbiased MMD² estimate: mean off-diagonal k(x, x') + mean off-diagonal k(y, y') - 2 mean k(x, y)."""
    m, n = x.shape[0], y.shape[0]
    kxx = polynomial_kernel(x, x, **kernel)
    kyy = polynomial_kernel(y, y, **kernel)
    kxy = polynomial_kernel(x, y, **kernel)
    sxx = (kxx.sum() - kxx.diagonal().sum()) / (m * (m - 1))
    syy = (kyy.sum() - kyy.diagonal().sum()) / (n * (n - 1))
    return float(sxx + syy - 2 * kxy.mean())


@dataclass(frozen=True)
class KID:
    mean: float
    std: float
    subsets: int
    subset_size: int


def kid(features_a: torch.Tensor, features_b: torch.Tensor, subsets: int = 100, subset_size: int | None = None,
        seed: int = 0, degree: int = 3, gamma: float | None = None, coef0: float = 1.0) -> KID:
    """KID: unbiased MMD² over ``subsets`` random subsets of ``subset_size`` features drawn without replacement
    from each set (torch-fidelity's defaults: 100 subsets of 1000). ``subset_size=None`` takes
    min(1000, N_a, N_b), so small datasets (the paper's: 35 meshes x 5 views) work; an explicit size larger than a
    set is an error rather than a silent cut."""
    a, b = _check_pair(features_a, features_b)
    smaller = min(a.shape[0], b.shape[0])
    size = min(1000, smaller) if subset_size is None else int(subset_size)
    if size < 2:
        raise MetricError(f"KID subset_size must be >= 2, got {size}")
    if size > smaller:
        raise MetricError(f"KID subset_size {size} is larger than the feature sets ({a.shape[0]} and {b.shape[0]} "
                          f"vectors); use subset_size <= {smaller}")
    if subsets < 1:
        raise MetricError(f"KID subsets must be >= 1, got {subsets}")
    gen = torch.Generator().manual_seed(int(seed))
    values = []
    for _ in range(subsets):
        ia = torch.randperm(a.shape[0], generator=gen)[:size]
        ib = torch.randperm(b.shape[0], generator=gen)[:size]
        values.append(mmd2_unbiased(a[ia], b[ib], degree=degree, gamma=gamma, coef0=coef0))
    v = torch.tensor(values, dtype=torch.float64)
    return KID(float(v.mean()), float(v.std(unbiased=False)) if len(values) > 1 else 0.0, int(subsets), size)
