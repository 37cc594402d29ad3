"""3D Gaussian Splatting (3DGS) exports as regbench clouds: attribute names, class codes, conversions.

A 3DGS PLY stores per Gaussian its centre (x, y, z), spherical-harmonic colour (``f_dc_0..2`` and
``f_rest_*``), an opacity **logit**, log scales (``scale_0..2``) and a rotation quaternion (``rot_0..3``,
w first). A :class:`~regbench.types.PointCloud` carries them in its attribute table under the names below,
converted to physical values: opacity α ∈ (0, 1), scales in metres, unit quaternions.

Ground-truth classes (``gs-scenes`` and any labelled export) live in the integer attribute
:data:`GS_CLASS`: :data:`PRIMARY` (the scene's surfaces, ground included) and three kinds of noise —
:data:`FLOATER`, :data:`SKY`, :data:`CEILING`. Any other value (e.g. −1 for an outlier a perturbation
added) counts as noise.
"""

from __future__ import annotations

import numpy as np

#: Attribute names on :attr:`PointCloud.attributes`.
OPACITY = "opacity"  # (N,) α = sigmoid(logit) ∈ (0, 1)
SCALE = "scale"  # (N,3) metres = exp(log scale)
ROTATION = "rotation"  # (N,4) unit quaternion (w, x, y, z); PointCloud.transformed rotates it
F_DC = "f_dc"  # (N,3) SH degree-0 coefficients
F_REST = "f_rest"  # (N,3·((d+1)²−1)) higher SH coefficients, in the file's order
GS_CLASS = "gs_class"  # (N,) int ground-truth class

PRIMARY, FLOATER, SKY, CEILING = 0, 1, 2, 3
CLASS_NAMES = {PRIMARY: "primary", FLOATER: "floater", SKY: "sky", CEILING: "ceiling"}
#: Normalising constant of the degree-0 real SH basis function (1 / (2√π)).
SH_C0 = 0.28209479177387814


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Elementwise logistic function, overflow-safe."""
    x = np.asarray(x, dtype=np.float64)
    return np.exp(-np.logaddexp(0.0, -x))


def logit(p: np.ndarray, eps: float = 1e-7) -> np.ndarray:
    """Inverse of :func:`sigmoid`, with p clipped to [eps, 1 − eps]."""
    p = np.clip(np.asarray(p, dtype=np.float64), eps, 1.0 - eps)
    return np.log(p) - np.log1p(-p)


def dc_color(f_dc: np.ndarray) -> np.ndarray:
    """(N,3) RGB in [0, 1] from degree-0 SH coefficients, as 3DGS renders them: clamp(0.5 + C0·f_dc)."""
    return np.clip(0.5 + SH_C0 * np.asarray(f_dc, dtype=np.float64), 0.0, 1.0)


def dc_from_color(rgb: np.ndarray) -> np.ndarray:
    """Degree-0 SH coefficients whose :func:`dc_color` is ``rgb`` (N,3) in [0, 1]."""
    return (np.asarray(rgb, dtype=np.float64) - 0.5) / SH_C0


def is_primary(classes: np.ndarray) -> np.ndarray:
    """(N,) bool: the points a cleaning should keep (class :data:`PRIMARY`)."""
    return np.asarray(classes) == PRIMARY
