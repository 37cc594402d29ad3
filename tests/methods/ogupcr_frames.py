"""Tiny private reader of the shared RGB-D test frames for the og-upcr tests (not the ``rgbd:`` loader).

SUN3D studyroom (3DMatch RGB-D, c2w ``.pose.txt``) and Redwood living-room1 (``trajectory.log``, c2w), both
uint16 millimetre depth, read with PIL and resized to 128×128 with K rescaled.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from PIL import Image

from regbench.rgbd import RGBDFrame

from ..conftest import shared

SUN3D = "3dmatch-rgbd-sun3d-studyroom-nvblox"
REDWOOD = "open3d-redwood-livingroom1-rgbd"


def _frame(color: str, depth: str, K: np.ndarray, pose: np.ndarray, frame_id: str, size: int) -> RGBDFrame:
    rgb = np.asarray(Image.open(color).convert("RGB"), dtype=np.float64) / 255.0
    d = np.asarray(Image.open(depth), dtype=np.float64) / 1000.0
    return RGBDFrame(rgb, d, K, pose, frame_id=frame_id).resized(size)


@cache
def sun3d(frame: int, size: int = 128) -> RGBDFrame:
    """SUN3D studyroom frame 0, 1, 2, 116 or 422 (skips when the shared data is absent)."""
    root = shared(SUN3D)
    stem = root / "seq-01" / f"frame-{frame:06d}"
    K = np.loadtxt(root / "camera-intrinsics.txt")
    pose = np.loadtxt(f"{stem}.pose.txt")
    return _frame(f"{stem}.color.png", f"{stem}.depth.png", K, pose, f"{frame:06d}", size)


@cache
def redwood(frame: int, size: int = 128) -> RGBDFrame:
    """Redwood living-room1 frame 0..4 (skips when the shared data is absent)."""
    root = shared(REDWOOD)
    numbers = np.array((root / "trajectory.log").read_text().split(), dtype=np.float64)
    poses = numbers.reshape(-1, 19)[:, 3:].reshape(-1, 4, 4)  # blocks: "i j n" then 4 rows of 4
    K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
    return _frame(
        str(root / "color" / f"{frame:05d}.jpg"),
        str(root / "depth" / f"{frame:05d}.png"),
        K,
        poses[frame],
        f"{frame:05d}",
        size,
    )
