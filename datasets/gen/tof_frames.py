"""Simulated ToF frames of the ``tof`` dataset: one view per (fps, pose, target size, frame k).

Frame k of a frame rate is drawn from ``SeedSequence(seed, spawn_key=(1, fps, k))``, so it is the same
whatever the pose, target size or pair count; the satellite model comes from spawn key (0,), the room from
(3,), the target of size n from (2, n) (the dataset's docstring tells the whole protocol).
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np

from regbench.datasets.gen.satellite import make_satellite
from regbench.datasets.gen.tof_camera import (
    FRAME_RATES,
    LABEL_CLUTTER,
    LABEL_FLYING,
    LABEL_OBJECT,
    ToFScene,
    ToFView,
    make_scene,
    render_frame,
)
from regbench.geometry import invert
from regbench.types import PointCloud


def seeded(seed: int, *key: int) -> np.random.Generator:
    """The generator of spawn key ``key`` under ``seed`` (each part of a pair draws from its own)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


class ToFGenerator:
    """The simulated views, keyed by pair id ``f"fps{fps}-{pose}-{target_size}-{k:02d}"``."""

    def __init__(
        self,
        *,
        seed: int,
        distance: float,
        fps: Sequence[int],
        poses: Sequence[str],
        target_sizes: Sequence[int],
        frames_per_setting: int,
    ) -> None:
        self.seed, self.distance = seed, distance
        self._keys = {
            f"fps{f}-{p}-{n}-{k:02d}": (f, p, n, k)
            for f in fps
            for p in poses
            for n in target_sizes
            for k in range(frames_per_setting)
        }

    def pair_ids(self) -> list[str]:
        return list(self._keys)

    @cached_property
    def scene(self) -> ToFScene:
        satellite = make_satellite(seeded(self.seed, 0))
        return make_scene(satellite, seeded(self.seed, 3), distance=self.distance)

    def target(self, size: int) -> PointCloud:
        """The CAD model sampled uniformly by area to ``size`` points, with normals (model frame)."""
        points, normals = self.scene.satellite.sample(size, seeded(self.seed, 2, size))
        return PointCloud(points, normals)

    def view(self, pair_id: str) -> ToFView:
        """Render the pair's frame (the camera-frame cloud, with labels) against its target."""
        fps, pose, size, k = self._keys[pair_id]
        level = FRAME_RATES[fps]
        frame = render_frame(self.scene, level, seeded(self.seed, 1, fps, k))
        cloud, index = frame.cloud()
        labels = cloud.labels
        meta = {
            "fps": fps,
            "target_size": size,
            "frame": k,
            "distance": self.scene.distance,
            "wall_distance": self.scene.wall_distance,
            "noise_a_m": level.a,
            "noise_b_m_per_m2": level.b,
            "sigma_at_distance_m": float(level.sigma(self.scene.distance)),
            "p_flying": level.p_flying,
            "n_object": int(np.count_nonzero(labels == LABEL_OBJECT)),
            "n_clutter": int(np.count_nonzero(labels == LABEL_CLUTTER)),
            "n_flying": int(np.count_nonzero(labels == LABEL_FLYING)),
        }
        extras = {"K": frame.intrinsics.K, "image_shape": frame.intrinsics.shape, "pixel_index": index}
        return ToFView(cloud, self.target(size), invert(self.scene.T_cam_model), pose, meta, extras)
