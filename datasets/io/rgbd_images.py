"""Colour and depth images of RGB-D frames (PNG, JPEG, any format Pillow reads), checked before decoding.

Depth images keep their stored integers: a 16-bit PNG is returned as ``uint16`` (never squeezed to 8 bits),
so the caller converts it to metres with the layout's depth scale. A missing, truncated or corrupt image is a
:class:`~regbench.errors.PairLoadError` naming the file (the pair is skipped, the run goes on).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from regbench.datasets.io.common import fail

__all__ = ["MAX_PIXELS", "depth_to_metres", "read_color", "read_depth_raw", "resize_color"]

#: The largest image read (pixels); real RGB-D frames are ≤ 1296×968 (ScanNet colour). Checked from the
#: header, so a file declaring 10⁹ pixels costs nothing.
MAX_PIXELS = 1 << 25


def _open(path: Path) -> Image.Image:
    """The decoded image; any failure (missing, not an image, truncated) raises naming ``path``."""
    if not path.is_file():
        raise fail(path, "missing file (expected an image)")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            image = Image.open(path)
            width, height = image.size
            if width < 1 or height < 1 or width * height > MAX_PIXELS:
                raise fail(path, f"declares {width}×{height} px (at most {MAX_PIXELS} pixels are read)")
            image.load()  # decodes now: a truncated file fails here, not later in numpy
    except (
        OSError,
        SyntaxError,
        ValueError,
        Image.DecompressionBombError,
        Image.DecompressionBombWarning,
    ) as exc:
        raise fail(path, f"not a readable image (truncated or corrupt: {exc})") from exc
    return image


def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) float64 RGB in [0, 1]; 8-bit images are divided by 255, 16-bit ones by 65535."""
    image = _open(path)
    if image.mode in ("I;16", "I;16B", "I;16L", "I"):
        grey = np.asarray(image, dtype=np.float64) / 65535.0
        return np.repeat(np.clip(grey, 0.0, 1.0)[..., None], 3, axis=2)
    rgb = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    return rgb


def read_depth_raw(path: Path) -> np.ndarray:
    """(H, W) stored depth values: ``uint16`` for a 16-bit PNG, ``float32`` for a float image.

    Raises:
        PairLoadError: for a colour image (a depth map has one channel) or an 8-bit one (millimetres do not
            fit in 8 bits, so an 8-bit "depth" file is almost surely a preview image).
    """
    image = _open(path)
    if image.mode in ("I;16", "I;16B", "I;16L"):
        return np.asarray(image).astype(np.uint16)
    if image.mode == "I":  # some encoders store 16-bit PNGs as 32-bit integer images
        raw = np.asarray(image)
        if raw.min() < 0 or raw.max() > 65535:
            raise fail(path, "32-bit depth values outside 0…65535")
        return raw.astype(np.uint16)
    if image.mode == "F":
        return np.asarray(image, dtype=np.float32)
    raise fail(path, f"expected a single-channel 16-bit depth image, got Pillow mode {image.mode!r}")


def depth_to_metres(
    raw: np.ndarray,
    scale: float,
    *,
    invalid: tuple[float, ...] = (),
    depth_max: float | None = None,
) -> np.ndarray:
    """(H, W) float64 metres from stored values: ``raw · scale``, with 0 where the pixel is invalid.

    Args:
        raw: (H, W) stored depth values.
        scale: metres per stored unit (mm → 0.001, TUM → 1/5000).
        invalid: stored values that mean "no return" besides 0 (7-Scenes writes 65535).
        depth_max: metres; farther pixels become invalid (None keeps all).
    """
    raw64 = np.asarray(raw, dtype=np.float64)
    bad = ~np.isfinite(raw64) | (raw64 <= 0)
    for value in invalid:
        bad |= raw64 == value
    depth = np.where(bad, 0.0, raw64 * scale)
    if depth_max is not None:
        depth[depth > depth_max] = 0.0
    return depth


def resize_color(color: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W, 3) [0, 1] colour resampled to (height, width, 3) by Pillow's box filter (area average).

    For layouts whose colour camera has another resolution than the depth one (ScanNet: 1296×968 colour,
    640×480 depth, registered so that the frames share the depth intrinsics after resizing).
    """
    image = Image.fromarray(np.round(np.clip(color, 0.0, 1.0) * 255.0).astype(np.uint8))
    return np.asarray(image.resize((width, height), Image.Resampling.BOX), dtype=np.float64) / 255.0
