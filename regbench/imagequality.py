"""PSNR and SSIM between two images with values in [0, L] (orthophotos: L = 1).

SSIM follows Wang, Bovik, Sheikh & Simoncelli (IEEE TIP 2004): local means, variances and covariance
under a Gaussian window (σ = 1.5 px, truncated at 3.5 σ: an 11×11 window), population (not sample)
statistics, C1 = (K1 L)², C2 = (K2 L)² with K1 = 0.01, K2 = 0.03, the map averaged per channel and then
over channels. As in scikit-image's ``structural_similarity(gaussian_weights=True, sigma=1.5,
use_sample_covariance=False)``, the filters reflect at the border and the mean leaves out a border of
half the window (5 px), where the window reaches outside the image.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter

K1, K2 = 0.01, 0.03
SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5
#: Pixels of border left out of the SSIM mean: half the 11×11 window.
SSIM_BORDER = int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5)


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim not in (2, 3):
        raise ValueError(f"images must be (H,W) or (H,W,C) of one shape, got {a.shape} and {b.shape}")
    return (a, b) if a.ndim == 3 else (a[..., None], b[..., None])


def psnr(a: np.ndarray, b: np.ndarray, *, data_range: float = 1.0, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio in dB, 10·log10(L² / MSE), the MSE over every pixel and channel (or over
    the pixels where the (H,W) ``mask`` is true); +inf for identical images."""
    a, b = _pair(a, b)
    err = (a - b) ** 2
    if mask is not None:
        err = err[np.asarray(mask, dtype=bool)]
    mse = float(err.mean())
    return float("inf") if mse == 0.0 else float(10.0 * np.log10(data_range**2 / mse))


def ssim_map(a: np.ndarray, b: np.ndarray, *, data_range: float = 1.0) -> np.ndarray:
    """The (H,W) SSIM map (the mean over channels of each channel's map)."""
    a, b = _pair(a, b)
    c1, c2 = (K1 * data_range) ** 2, (K2 * data_range) ** 2
    sigma = (SSIM_SIGMA, SSIM_SIGMA, 0.0)  # no smoothing across channels

    def blur(x: np.ndarray) -> np.ndarray:
        return gaussian_filter(x, sigma, mode="reflect", truncate=SSIM_TRUNCATE)

    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a**2
    var_b = blur(b * b) - mu_b**2
    cov = blur(a * b) - mu_a * mu_b
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return (num / den).mean(axis=-1)


def ssim(a: np.ndarray, b: np.ndarray, *, data_range: float = 1.0, mask: np.ndarray | None = None) -> float:
    """Mean SSIM (1 for identical images): over the map without its :data:`SSIM_BORDER`, or over the
    pixels where the (H,W) ``mask`` is true (then the border is kept: the mask decides)."""
    s = ssim_map(a, b, data_range=data_range)
    if mask is not None:
        return float(s[np.asarray(mask, dtype=bool)].mean())
    k = SSIM_BORDER
    if min(s.shape) <= 2 * k:
        raise ValueError(f"SSIM needs images larger than {2 * k}×{2 * k} px, got {s.shape}")
    return float(s[k:-k, k:-k].mean())
