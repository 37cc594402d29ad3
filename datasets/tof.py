"""The ``tof`` dataset (ToF seed 003): simulated or recorded ToF frames of a satellite against its CAD model.

**Generator** (``root=None``; :mod:`regbench.datasets.gen.tof_frames`). A seeded procedural satellite
(:mod:`regbench.datasets.gen.satellite`) hangs ``distance`` in front of a simulated 320×240 ToF camera in a
dark room (:mod:`regbench.datasets.gen.tof_camera`:
range noise per frame-rate mode, flying pixels, wall, floor, wire and clutter, per-point labels 1 object /
0 clutter / −1 flying). One pair per (fps, pose, target size, frame k), id
``f"fps{fps}-{pose}-{target_size}-{k:02d}"``, e.g. ``fps5-pose2-20000-03``. The source is the whole
frame (background included: removing it is a preprocessing stage); the target is the CAD model sampled
uniformly by area to ``target_size`` points (with normals) in the model frame. Frame k of a frame rate is
drawn from ``SeedSequence(seed, spawn_key=(1, fps, k))``, so it is the same whatever the pose, target
size or pair count, as the seed reuses its 5 inputs per setting; the model comes from spawn key (0,),
the room from (3,), the target of size n from (2, n).

**Loader** (``root`` = a folder; :mod:`regbench.datasets.io.tof_folder`): a user's own frames in the layout
of ``docs/tof-layout.md``.

**Starting poses** (the seed's three "alignments"). A preset R_p is the whole rotation between source and
target: the source is the camera-frame cloud moved by T_source←camera = [R_p | p]·T_model←camera, where p
is the model origin in camera coordinates (the hanging point). So x_source = R_p·x_model + p, and
T_gt = [R_p | p]⁻¹ exactly (target ← source), whatever the camera's view. The camera centre in source
coordinates is ``pair.extras["viewpoint"]`` (for sensor-oriented normals). Euler angles are extrinsic
x, then y, then z (R_p = R_z(γ)·R_y(β)·R_x(α), scipy's ``"xyz"``):

========  ======================  ==========  ==============================================
name      (α, β, γ) degrees       angle       meaning
========  ======================  ==========  ==============================================
camera    —                       —           the raw camera frame, T_gt = T_model←camera
aligned   (0, 0, 0)               0°          source axes parallel to the model's
pose1     (90, 90, 0)             120.00°     two 90° rotations about two axes (seed pose 1)
pose2     (20, 25, 30)            40.42°      smaller rotations about all three axes
pose3     (−35, 15, −25)          42.62°      smaller rotations about all three axes
========  ======================  ==========  ==============================================

``T_init`` is the identity (the dataset gives no initial estimate). Success by default is
:data:`TOF_SUCCESS`: RRE < 5° and RTE < 0.1 m (2v; the source origin lies ~1 m from the model, so a 5°
error already moves the translation by ~9 cm); τ = 0.05 m, the seed's voxel v (docs/algorithms.md §7).
"""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Integral, Real
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Modality, RootedDataset, RootKind, hash_files, hash_generator, unit_to_metres
from regbench.datasets.gen.tof_camera import FRAME_RATES, ToFScene, ToFView
from regbench.datasets.gen.tof_frames import ToFGenerator
from regbench.datasets.io.tof_folder import ToFFolder
from regbench.datasets.options import integer_option, pair_count_limit, pairs_option, size_limit
from regbench.errors import ConfigError, PairLoadError
from regbench.geometry import axis_angle_rotation, invert, make_transform
from regbench.types import Pair

__all__ = ["POSES", "POSE_ANGLES_DEG", "TOF_SUCCESS", "ToFDataset", "pose_rotation", "pose_transforms"]

#: Starting-pose presets: extrinsic x-y-z Euler angles in degrees; ``camera`` keeps the camera frame.
POSES: dict[str, tuple[float, float, float] | None] = {
    "camera": None,
    "aligned": (0.0, 0.0, 0.0),
    "pose1": (90.0, 90.0, 0.0),
    "pose2": (20.0, 25.0, 30.0),
    "pose3": (-35.0, 15.0, -25.0),
}
#: Geodesic angle of each preset's rotation, degrees (the table in the module docstring).
POSE_ANGLES_DEG: dict[str, float] = {"aligned": 0.0, "pose1": 120.0, "pose2": 40.4208, "pose3": 42.6163}
TOF_SUCCESS = "rre_deg<5,rte_m<0.1"
#: Most target points: sampling the CAD model takes about 200 bytes per point (measured at 400000).
MAX_TARGET_SIZE = 5_000_000
#: Most generated frames per (fps, pose, target size).
MAX_FRAMES_PER_SETTING = 1000
_WHY_TARGET = "sampling the target takes about 200 bytes per point: some 1 GiB at the limit"
_WHY_FRAMES = "frames × fps × poses × target sizes are the pairs, planned in memory before the run"
_TAU_M = 0.05


def pose_rotation(name: str) -> np.ndarray:
    """The (3,3) rotation R_p of preset ``name`` (not ``camera``): R_z(γ)·R_y(β)·R_x(α)."""
    angles = POSES[name]
    if angles is None:
        raise ValueError("the camera preset has no rotation of its own")
    a, b, c = np.radians(angles)
    return (
        axis_angle_rotation(np.eye(3)[2], c)
        @ axis_angle_rotation(np.eye(3)[1], b)
        @ axis_angle_rotation(np.eye(3)[0], a)
    )


def pose_transforms(pose: str, T_model_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(T_source_cam, T_gt)`` of a preset for a frame whose GT is T_model←camera (module docstring)."""
    if POSES[pose] is None:
        return np.eye(4), np.array(T_model_cam, dtype=np.float64)
    p = invert(T_model_cam)[:3, 3]
    placed = make_transform(pose_rotation(pose), p)  # source ← model
    return placed @ T_model_cam, invert(placed)


# --------------------------------------------------------------------------------------------------------
# Options
# --------------------------------------------------------------------------------------------------------


def _items(name: str, value: object) -> list[object]:
    if isinstance(value, str):
        return [s.strip() for s in value.split(",") if s.strip()]
    if isinstance(value, Sequence):
        return list(value)
    return [value]


def _int_list(
    name: str,
    value: object,
    allowed: Sequence[int] | None = None,
    minimum: int = 1,
    at_most: int | None = None,
    why: str = "",
) -> tuple[int, ...]:
    """``"5,10"``, ``[5, 10]`` or ``5`` → (5, 10); ConfigError naming the option otherwise."""
    out = []
    for item in _items(name, value):
        try:
            number = int(item) if isinstance(item, str) else item
        except ValueError:
            number = None
        if isinstance(number, bool) or not isinstance(number, Integral) or number < minimum:
            raise ConfigError(f"tof: {name} must be integers ≥ {minimum}, got {value!r}")
        if allowed is not None and number not in allowed:
            raise ConfigError(f"tof: {name} {number} is not one of {', '.join(map(str, allowed))}")
        if at_most is not None:
            size_limit("tof", name, number, at_most, why)
        out.append(int(number))
    if not out:
        raise ConfigError(f"tof: {name} is empty")
    return tuple(dict.fromkeys(out))


def _pose_list(value: object) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(str(p).strip() for p in _items("poses", value)))
    unknown = [p for p in names if p not in POSES]
    if not names or unknown:
        raise ConfigError(f"tof: unknown pose preset {unknown or value!r}; known: {', '.join(POSES)}")
    return names


def _fps_list(value: object) -> tuple[int, ...]:
    if isinstance(value, str) and value.strip() == "all":
        return tuple(FRAME_RATES)
    return _int_list("fps", value, tuple(FRAME_RATES))


class ToFDataset(RootedDataset):
    """ToF frames of a satellite model against its CAD target: generated (``root=None``) or a folder.

    Options:
        root: None for the generator, else a folder in the layout of ``docs/tof-layout.md``.
        pairs, points, seed: see :class:`~regbench.dataset.Dataset` (``points`` is left to the runner).
        fps: frame-rate modes, ``10``, ``"5,10,15,25"`` or ``"all"`` (generator default 10; for a folder,
            keeps only frames in ``frames/<fps>fps/`` subfolders of those rates; default all frames).
        target_size: target points, an int or a list (generator; a folder's mesh CAD). Default 20000.
        poses: starting-pose presets, comma-separated (generator default ``"pose1,pose2,pose3"``, folder
            default ``"camera"``).
        frames_per_setting: frames per (fps, pose, size) of the generator (the seed averages over 5).
        distance: the generator's camera-to-model distance in metres (0.3–2.0).
        unit: length unit of a folder's CAD model, PLY/PCD frames and pose translations.

    Raises:
        ConfigError: for a bad option. DatasetError: for a folder that cannot be opened (missing CAD model,
            intrinsics needed by depth images, no frames, unreadable ``poses.txt``).
    """

    name: ClassVar[str] = "tof"
    modality: ClassVar[Modality] = "tof"
    version: ClassVar[str] = "1"
    default_success: ClassVar[str] = TOF_SUCCESS
    default_perturbation: ClassVar[str] = ""
    samples_points: ClassVar[bool] = False
    root_kind: ClassVar[RootKind] = "dir"
    root_expects: ClassVar[str] = "a folder with intrinsics, cad.ply and frames/ (docs/tof-layout.md)"
    root_optional: ClassVar[bool] = True

    def __init__(
        self,
        root: str | Path | None = None,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        fps: int | str | Sequence[int] | None = None,
        target_size: int | str | Sequence[int] = 20000,
        poses: str | Sequence[str] | None = None,
        frames_per_setting: int = 5,
        distance: float = 1.0,
        unit: str = "m",
    ) -> None:
        seed = integer_option("tof", "seed", seed, 0)
        pairs = None if pairs is None else pairs_option("tof", pairs)
        if points is not None:  # the runner subsamples each frame to it
            points = integer_option("tof", "points", points, 1, at_most=MAX_TARGET_SIZE, why=_WHY_TARGET)
        super().__init__(root, pairs=pairs, points=points, seed=seed)
        self.fps = _fps_list(fps) if fps is not None else ((10,) if root is None else None)
        self.target_sizes = _int_list(
            "target_size", target_size, minimum=100, at_most=MAX_TARGET_SIZE, why=_WHY_TARGET
        )
        self.frames_per_setting = _int_list(
            "frames_per_setting", frames_per_setting, at_most=MAX_FRAMES_PER_SETTING, why=_WHY_FRAMES
        )[0]
        if isinstance(distance, bool) or not isinstance(distance, Real) or not 0.3 <= distance <= 2.0:
            raise ConfigError(f"tof: distance must be a length in [0.3, 2.0] m, got {distance!r}")
        self.distance = float(distance)
        self.poses = _pose_list(
            poses if poses is not None else ("pose1,pose2,pose3" if root is None else "camera")
        )
        if not isinstance(unit, str):
            raise ConfigError(f"tof: unit must be a unit name such as m or mm, got {unit!r}")
        try:
            self.unit_scale = unit_to_metres(unit, where="unit")
        except PairLoadError as exc:
            raise ConfigError(f"tof: {exc.message}") from None
        self.unit = unit
        self._backend: ToFGenerator | ToFFolder
        if self.root is None:
            n_fps = len(self.fps or ())
            count = self.frames_per_setting * n_fps * len(self.poses) * len(self.target_sizes)
            pair_count_limit("tof", count, "frames_per_setting × fps × poses × target_size")
            self._backend = ToFGenerator(
                seed=self.seed,
                distance=self.distance,
                fps=self.fps or (),
                poses=self.poses,
                target_sizes=self.target_sizes,
                frames_per_setting=self.frames_per_setting,
            )
        else:
            self._backend = ToFFolder(
                self.root,
                fps=self.fps,
                poses=self.poses,
                target_sizes=self.target_sizes,
                seed=self.seed,
                unit_scale=self.unit_scale,
            )
        ids = self._backend.pair_ids()
        self._ids = tuple(ids[:pairs] if pairs is not None else ids)
        self._index = set(self._ids)

    def pair_ids(self) -> Sequence[str]:
        return self._ids

    def load(self, pair_id: str) -> Pair:
        if pair_id not in self._index:
            first, last = (self._ids[0], self._ids[-1]) if self._ids else ("", "")
            raise PairLoadError(
                f"tof: unknown pair id {pair_id!r}; ids run {first!r} … {last!r}", field="pair_id"
            )
        view = self._backend.view(pair_id)
        if view.T_model_cam is None and POSES[view.pose] is not None:
            assert isinstance(self._backend, ToFFolder)  # simulated frames always know their pose
            raise PairLoadError(
                f"{view.source}: pose preset {view.pose!r} needs the frame's pose "
                f"({self._backend.pose_source()})",
                path=str(view.source),
            )
        return _make_pair(pair_id, view)

    def input_files(self) -> Sequence[Path]:
        return self._backend.files() if isinstance(self._backend, ToFFolder) else []

    def input_hash(self) -> str:
        if isinstance(self._backend, ToFFolder):
            return hash_files(self._backend.files())
        # Only what decides a pair's content: the fps/pose/size lists and counts only choose which pairs.
        return hash_generator(self.name, self.version, seed=self.seed, distance=self.distance)

    @property
    def scene(self) -> ToFScene | None:
        """The generator's scene (its ``satellite`` is the CAD model, model frame); None for a folder."""
        return self._backend.scene if isinstance(self._backend, ToFGenerator) else None

    def default_tau(self) -> float:
        """τ = 0.05 m, the seed's voxel size v."""
        return _TAU_M

    def default_taus(self) -> list[float]:
        """The headline τ = v = 0.05 m first, then the seed-style curve τ ∈ {0.5, 1.5, 2}·v."""
        v = self.default_tau()
        return [v, 0.5 * v, 1.5 * v, 2.0 * v]

    def options(self) -> dict[str, Any]:
        return {
            **super().options(),
            "fps": None if self.fps is None else ",".join(map(str, self.fps)),
            "target_size": ",".join(map(str, self.target_sizes)),
            "poses": ",".join(self.poses),
            "frames_per_setting": self.frames_per_setting,
            "distance": self.distance,
            "unit": self.unit,
        }


def _make_pair(pair_id: str, view: ToFView) -> Pair:
    """The pair of a camera-frame view under its pose preset; ``extras`` carry the camera in source frame."""
    if view.T_model_cam is None:
        extras = {"viewpoint": np.zeros(3), **view.extras}
        return Pair(pair_id, view.cloud, view.target, T_gt=None, meta={**view.meta, "pose": view.pose},
                    extras=extras)  # fmt: skip
    T_source_cam, T_gt = pose_transforms(view.pose, view.T_model_cam)
    meta = {**view.meta, "pose": view.pose, "pose_angle_deg": POSE_ANGLES_DEG.get(view.pose)}
    extras = {"viewpoint": T_source_cam[:3, 3].copy(), "T_source_camera": T_source_cam, **view.extras}
    cloud = view.cloud.transformed(T_source_cam)
    return Pair(pair_id, cloud, view.target, T_gt=T_gt, meta=meta, extras=extras)
