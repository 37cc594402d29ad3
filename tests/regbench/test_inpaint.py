"""Telea inpainting (regbench.inpaint): exact on a linear ramp, close on a smooth image, and against
OpenCV's INPAINT_TELEA where OpenCV is installed."""

from __future__ import annotations

import numpy as np
import pytest

from regbench.inpaint import inpaint_telea

H, W = 64, 64
Y, X = np.mgrid[0:H, 0:W]
SMOOTH = 0.5 + 0.3 * np.sin(X / 7.0) * np.cos(Y / 9.0)
HOLES = {
    "disc": (X - 30) ** 2 + (Y - 34) ** 2 <= 8**2,
    "scattered": np.random.default_rng(0).random((H, W)) < 0.3,
    "band": np.abs(X - Y) < 3,
}


def test_a_linear_ramp_is_filled_exactly() -> None:
    """Telea's first-order estimate I(q) + ∇I(q)·(p − q) is exact on a plane of intensities."""
    ramp = 0.1 + 0.008 * X + 0.004 * Y
    out = inpaint_telea(ramp, HOLES["disc"])
    assert np.abs(out - ramp).max() < 1e-9
    assert np.array_equal(out[~HOLES["disc"]], ramp[~HOLES["disc"]])  # known pixels untouched


@pytest.mark.parametrize("name", list(HOLES))
def test_a_smooth_image_is_filled_closely(name: str) -> None:
    holes = HOLES[name]
    rgb = np.dstack([SMOOTH, 1.0 - SMOOTH, SMOOTH**2])
    out = inpaint_telea(rgb, holes)
    assert out.shape == rgb.shape
    err = np.abs(out - rgb)[holes]
    # The disc is 17 px across in a texture of period ≥ 44 px: its centre is extrapolated 8 px.
    assert err.mean() < 0.025 and err.max() < 0.15, (err.mean(), err.max())
    # The fill beats the mean of the known pixels by far: it follows the image.
    assert err.mean() < 0.2 * np.abs(rgb[~holes].mean(axis=0) - rgb[holes]).mean()


def test_nothing_to_fill_and_bad_input() -> None:
    assert np.array_equal(inpaint_telea(SMOOTH, np.zeros((H, W), dtype=bool)), SMOOTH)
    with pytest.raises(ValueError, match="holes"):
        inpaint_telea(SMOOTH, np.zeros((H, W + 1), dtype=bool))
    with pytest.raises(ValueError, match="radius"):
        inpaint_telea(SMOOTH, HOLES["disc"], radius=0.5)


@pytest.mark.parametrize("name", list(HOLES))
def test_the_fill_is_at_least_as_close_as_opencv_telea(name: str) -> None:
    """OpenCV fills 8-bit images: both are scored against the true smooth image, ours on the same
    quantised input, with half a grey level of slack for the quantisation."""
    cv2 = pytest.importorskip("cv2", reason="OpenCV is not installed (extra ortho-ref)")
    holes = HOLES[name]
    u8 = np.round(SMOOTH * 255).astype(np.uint8)
    theirs = cv2.inpaint(u8, holes.astype(np.uint8), 3, cv2.INPAINT_TELEA) / 255.0
    ours = inpaint_telea(u8 / 255.0, holes)
    err_theirs = np.abs(theirs - SMOOTH)[holes].mean()
    err_ours = np.abs(ours - SMOOTH)[holes].mean()
    assert err_ours <= err_theirs + 0.5 / 255, (err_ours, err_theirs)
    assert np.abs(ours - theirs)[holes].mean() < 0.1  # the same method: the fills are alike
