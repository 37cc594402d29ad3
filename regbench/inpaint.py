"""Telea inpainting (A. Telea, "An image inpainting technique based on the fast marching method",
J. Graphics Tools 9(1), 2004), in numpy for float images.

Each hole pixel p is filled from the known pixels q within ``radius`` of it by Telea's first-order
estimate I(q) + ∇I(q)·(p − q), weighted by w = dir · dst · lev:

* dir = |(p − q)/|p − q| · N(p)|, N = ∇T / |∇T| the unit normal of the filling front (at least 1e-6);
* dst = 1 / |p − q|² (Telea's d0²/|p − q|² with d0 = 1 px);
* lev = 1 / (1 + |T(q) − T(p)|).

T is the distance to the hole's border. Telea computes it with the fast marching method and fills the
pixels in increasing T, one at a time. Here T is the exact Euclidean distance transform (signed: negative
in the known region, so ∇T is defined at the border), and the pixels are filled in shells of one pixel of
T at a time, every pixel of a shell from the pixels known before the shell (vectorised over the shell
and the window's offsets). ∇I(q) is the central difference where both neighbours are known, else the
one-sided one, else 0. Estimates are clipped to the range of the known values, since the first-order
term can overshoot at edges. OpenCV's ``INPAINT_TELEA`` orders the pixels exactly but takes 8-bit
images and normalises the first-order term differently; on smooth test images its fill is less accurate
than this one (a test compares them where OpenCV is installed).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt


def _offsets(radius: float) -> np.ndarray:
    """(K,2) integer (dy, dx) offsets with 0 < |offset| ≤ radius."""
    r = int(np.floor(radius))
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    keep = (dy**2 + dx**2 <= radius**2) & ((dy != 0) | (dx != 0))
    return np.column_stack([dy[keep], dx[keep]])


def _gradient(image: np.ndarray, known: np.ndarray, axis: int) -> np.ndarray:
    """(H,W,C) derivative of ``image`` along ``axis`` (0: rows, 1: columns) from known pixels only."""
    pad = np.pad(image, ((1, 1), (1, 1), (0, 0)))
    kpad = np.pad(known, 1)
    if axis == 0:
        prev, nxt = pad[:-2, 1:-1], pad[2:, 1:-1]
        kprev, knxt = kpad[:-2, 1:-1], kpad[2:, 1:-1]
    else:
        prev, nxt = pad[1:-1, :-2], pad[1:-1, 2:]
        kprev, knxt = kpad[1:-1, :-2], kpad[1:-1, 2:]
    kp, kn = kprev[..., None], knxt[..., None]
    central = (nxt - prev) / 2.0
    return np.where(kp & kn, central, np.where(kn, nxt - image, np.where(kp, image - prev, 0.0)))


def inpaint_telea(image: np.ndarray, holes: np.ndarray, *, radius: float = 3.0) -> np.ndarray:
    """``image`` (H,W) or (H,W,C) float with the pixels where the (H,W) bool ``holes`` is true filled
    (module docstring); a copy, float64. Holes out of reach of every known pixel keep their value."""
    holes = np.asarray(holes, dtype=bool)
    img = np.array(image, dtype=np.float64)
    flat = img.ndim == 2
    if flat:
        img = img[..., None]
    if holes.shape != img.shape[:2]:
        raise ValueError(f"holes {holes.shape} must match the image's {img.shape[:2]}")
    if radius < 1:
        raise ValueError(f"radius must be ≥ 1 px, got {radius}")
    known = ~holes
    if not holes.any() or not known.any():
        return img[..., 0] if flat else img
    lo, hi = img[known].min(axis=0), img[known].max(axis=0)
    t_map = distance_transform_edt(holes) - distance_transform_edt(known)  # signed: > 0 inside the holes
    gy, gx = np.gradient(t_map)
    norm = np.hypot(gy, gx)
    ny, nx = gy / np.maximum(norm, 1e-12), gx / np.maximum(norm, 1e-12)
    offsets = _offsets(radius)
    H, W = holes.shape
    todo = holes.copy()
    while todo.any():
        front = np.ceil(t_map[todo].min())
        shell = todo & (t_map <= front)  # the next one-pixel shell of the front
        ys, xs = np.nonzero(shell)
        grad_y, grad_x = _gradient(img, known, 0), _gradient(img, known, 1)
        num = np.zeros((len(ys), img.shape[2]))
        den = np.zeros(len(ys))
        for dy, dx in offsets:
            qy, qx = ys + dy, xs + dx
            inside = (qy >= 0) & (qy < H) & (qx >= 0) & (qx < W)
            qy, qx = np.clip(qy, 0, H - 1), np.clip(qx, 0, W - 1)
            use = inside & known[qy, qx]
            ry, rx = -dy, -dx  # p − q
            dist2 = float(ry * ry + rx * rx)
            cos = np.abs(ry * ny[ys, xs] + rx * nx[ys, xs]) / np.sqrt(dist2)
            w = np.maximum(cos, 1e-6) / dist2 / (1.0 + np.abs(t_map[qy, qx] - t_map[ys, xs]))
            w = np.where(use, w, 0.0)
            estimate = img[qy, qx] + grad_y[qy, qx] * ry + grad_x[qy, qx] * rx
            num += w[:, None] * estimate
            den += w
        filled = den > 0
        if not filled.any():
            break  # what is left cannot be reached (a hole wider than the image allows)
        fy, fx = ys[filled], xs[filled]
        img[fy, fx] = np.clip(num[filled] / den[filled, None], lo, hi)
        known[fy, fx] = True
        todo[fy, fx] = False
    return img[..., 0] if flat else img
