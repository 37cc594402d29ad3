"""PSNR and SSIM (regbench.imagequality) on cases with known answers, and against scikit-image."""

from __future__ import annotations

import math

import numpy as np
import pytest

from regbench.imagequality import K1, K2, SSIM_BORDER, psnr, ssim, ssim_map


def noisy_pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.random((40, 52, 3))
    return a, np.clip(a + rng.normal(0.0, 0.1, a.shape), 0.0, 1.0)


def test_identical_images_have_infinite_psnr_and_unit_ssim() -> None:
    a, _ = noisy_pair()
    assert psnr(a, a) == math.inf
    assert ssim(a, a) == pytest.approx(1.0, abs=1e-12)
    assert ssim(a[..., 0], a[..., 0]) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("d", [0.1, 0.01, 0.003])
def test_a_constant_offset_has_psnr_minus_20_log10_of_it(d: float) -> None:
    a = np.full((20, 30, 3), 0.4)
    assert psnr(a, a + d) == pytest.approx(-20.0 * math.log10(d), rel=1e-9)


@pytest.mark.parametrize("x,y", [(0.2, 0.6), (0.5, 0.5), (0.9, 0.1), (0.05, 0.08)])
def test_ssim_of_two_flat_images_is_the_luminance_term(x: float, y: float) -> None:
    """Flat images have zero variance, so SSIM = (2xy + C1)/(x² + y² + C1) · C2/C2 at every pixel."""
    c1 = K1**2
    expected = (2 * x * y + c1) / (x**2 + y**2 + c1)
    a, b = np.full((24, 24), x), np.full((24, 24), y)
    assert ssim(a, b) == pytest.approx(expected, rel=1e-9)
    assert np.allclose(ssim_map(a, b), expected)
    assert K2 == 0.03


def test_ssim_of_an_image_and_its_negative_is_negative() -> None:
    """I and 1 − I: equal variances, covariance −σ², so the structure term is (−2σ² + C2)/(2σ² + C2) < 0."""
    a, _ = noisy_pair()
    assert ssim(a, 1.0 - a) < -0.5


def test_the_masks_choose_the_pixels() -> None:
    a, b = noisy_pair()
    b[:10] = a[:10]
    top = np.zeros(a.shape[:2], dtype=bool)
    top[:10] = True
    assert psnr(a, b, mask=top) == math.inf
    assert psnr(a, b, mask=~top) < psnr(a, b)
    s = ssim_map(a, b)
    assert ssim(a, b) == pytest.approx(s[SSIM_BORDER:-SSIM_BORDER, SSIM_BORDER:-SSIM_BORDER].mean())
    with pytest.raises(ValueError, match="shape"):
        psnr(a, b[:, :-1])


@pytest.mark.parametrize("channels", [1, 3])
def test_ssim_and_psnr_agree_with_scikit_image(channels: int) -> None:
    metrics = pytest.importorskip("skimage.metrics", reason="scikit-image is not installed (extra ortho-ref)")
    a, b = noisy_pair(seed=channels)
    a, b = (a, b) if channels == 3 else (a[..., 0], b[..., 0])
    ref = metrics.structural_similarity(
        a,
        b,
        data_range=1.0,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        channel_axis=-1 if channels == 3 else None,
    )
    assert ssim(a, b) == pytest.approx(ref, abs=1e-9)
    assert psnr(a, b) == pytest.approx(metrics.peak_signal_noise_ratio(a, b, data_range=1.0), abs=1e-9)
