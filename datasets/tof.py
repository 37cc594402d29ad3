"""The ``tof`` dataset (ToF seed 003): simulated or recorded ToF frames of a satellite against its CAD model.

**Generator** (``root=None``). A seeded procedural satellite (:mod:`regbench.datasets.satellite`) hangs
``distance`` in front of a simulated 320×240 ToF camera in a dark room (:mod:`regbench.datasets.tof_camera`:
range noise per frame-rate mode, flying pixels, wall, floor, wire and clutter, per-point labels 1 object /
0 clutter / −1 flying). One pair per (fps, pose, target size, frame k), id
``f"fps{fps}-{pose}-{target_size}-{k:02d}"``, e.g. ``fps5-pose2-20000-03``. The source is the whole
frame (background included: removing it is a preprocessing stage); the target is the CAD model sampled
uniformly by area to ``target_size`` points (with normals) in the model frame. Frame k of a frame rate is
drawn from ``SeedSequence(seed, spawn_key=(1, fps, k))``, so it is the same whatever the pose, target
size or pair count, as the seed reuses its 5 inputs per setting; the model comes from spawn key (0,),
the room from (3,), the target of size n from (2, n).

**Loader** (``root`` = a folder): a user's own frames in the layout of ``docs/tof-layout.md``.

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
error already moves the translation by ~9 cm); τ = 0.05 m, the seed's voxel v (ALGORITHMS §7).
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from numbers import Integral, Real
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import open3d as o3d

from regbench.dataset import Dataset, Modality, hash_files, hash_generator, unit_to_metres
from regbench.datasets.readers import CLOUD_SUFFIXES, read_cloud, read_matrix, rigid_transform
from regbench.datasets.satellite import Mesh, make_satellite
from regbench.datasets.tof_camera import (
    FRAME_RATES,
    LABEL_CLUTTER,
    LABEL_FLYING,
    LABEL_OBJECT,
    Intrinsics,
    ToFScene,
    backproject,
    make_scene,
    render_frame,
)
from regbench.errors import ConfigError, DatasetError, PairLoadError
from regbench.geometry import axis_angle_rotation, invert, make_transform
from regbench.types import Pair, PointCloud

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
_TAU_M = 0.05
_CAD_STEM = "cad"
_MESH_SUFFIXES = (".stl", ".obj", ".off")
_DEPTH_SUFFIXES = (".png", ".npy")
_FRAME_SUFFIXES = (*_DEPTH_SUFFIXES, ".ply", ".pcd")
_FPS_FOLDER = re.compile(r"^(\d+)\s*fps$", re.IGNORECASE)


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
    name: str, value: object, allowed: Sequence[int] | None = None, minimum: int = 1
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


class ToFDataset(Dataset):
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
        if isinstance(seed, bool) or not isinstance(seed, Integral) or seed < 0:
            raise ConfigError(f"tof: seed must be an integer ≥ 0, got {seed!r}")
        if pairs is not None and (isinstance(pairs, bool) or not isinstance(pairs, Integral) or pairs < 1):
            raise ConfigError(f"tof: pairs must be an integer ≥ 1, got {pairs!r}")
        super().__init__(pairs=pairs, points=points, seed=int(seed))
        self.fps = _fps_list(fps) if fps is not None else ((10,) if root is None else None)
        self.target_sizes = _int_list("target_size", target_size, minimum=100)
        self.frames_per_setting = _int_list("frames_per_setting", frames_per_setting)[0]
        if isinstance(distance, bool) or not isinstance(distance, Real) or not 0.3 <= distance <= 2.0:
            raise ConfigError(f"tof: distance must be a length in [0.3, 2.0] m, got {distance!r}")
        self.distance = float(distance)
        self.root = None if root is None else Path(root)
        self.poses = _pose_list(
            poses if poses is not None else ("pose1,pose2,pose3" if root is None else "camera")
        )
        try:
            self.unit_scale = unit_to_metres(unit, where="unit")
        except PairLoadError as exc:
            raise ConfigError(f"tof: {exc.message}") from None
        self.unit = unit
        self._backend = _Generator(self) if self.root is None else _Folder(self, self.root)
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
        return self._backend.load(pair_id)

    def input_hash(self) -> str:
        return self._backend.input_hash()

    @property
    def scene(self) -> ToFScene | None:
        """The generator's scene (its ``satellite`` is the CAD model, model frame); None for a folder."""
        return self._backend.scene if isinstance(self._backend, _Generator) else None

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
            "root": None if self.root is None else str(self.root),
            "fps": None if self.fps is None else ",".join(map(str, self.fps)),
            "target_size": ",".join(map(str, self.target_sizes)),
            "poses": ",".join(self.poses),
            "frames_per_setting": self.frames_per_setting,
            "distance": self.distance,
            "unit": self.unit,
        }


def _seeded(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def _make_pair(
    pair_id: str, cloud: PointCloud, target: PointCloud, T_model_cam: np.ndarray | None, pose: str, meta: dict
) -> Pair:
    """The pair of a camera-frame cloud under a pose preset; ``extras`` carry the camera in source frame."""
    if T_model_cam is None:
        return Pair(
            pair_id, cloud, target, T_gt=None, meta={**meta, "pose": pose}, extras={"viewpoint": np.zeros(3)}
        )
    T_source_cam, T_gt = pose_transforms(pose, T_model_cam)
    angle = POSE_ANGLES_DEG.get(pose)
    meta = {**meta, "pose": pose, "pose_angle_deg": angle}
    extras = {"viewpoint": T_source_cam[:3, 3].copy(), "T_source_camera": T_source_cam}
    return Pair(pair_id, cloud.transformed(T_source_cam), target, T_gt=T_gt, meta=meta, extras=extras)


class _Generator:
    """Simulated frames (module docstring)."""

    def __init__(self, ds: ToFDataset) -> None:
        self.ds = ds
        assert ds.fps is not None
        self._keys = {
            f"fps{f}-{p}-{n}-{k:02d}": (f, p, n, k)
            for f in ds.fps
            for p in ds.poses
            for n in ds.target_sizes
            for k in range(ds.frames_per_setting)
        }

    def pair_ids(self) -> list[str]:
        return list(self._keys)

    @cached_property
    def scene(self) -> ToFScene:
        satellite = make_satellite(_seeded(self.ds.seed, 0))
        return make_scene(satellite, _seeded(self.ds.seed, 3), distance=self.ds.distance)

    def target(self, size: int) -> PointCloud:
        points, normals = self.scene.satellite.sample(size, _seeded(self.ds.seed, 2, size))
        return PointCloud(points, normals)

    def load(self, pair_id: str) -> Pair:
        fps, pose, size, k = self._keys[pair_id]
        level = FRAME_RATES[fps]
        frame = render_frame(self.scene, level, _seeded(self.ds.seed, 1, fps, k))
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
        pair = _make_pair(pair_id, cloud, self.target(size), invert(self.scene.T_cam_model), pose, meta)
        extras = {
            **pair.extras,
            "K": frame.intrinsics.K,
            "image_shape": frame.intrinsics.shape,
            "pixel_index": index,
        }
        return pair.replace(extras=extras)

    def input_hash(self) -> str:
        # Only what decides a pair's content: the fps/pose/size lists and counts only choose which pairs.
        return hash_generator(self.ds.name, self.ds.version, seed=self.ds.seed, distance=self.ds.distance)


# --------------------------------------------------------------------------------------------------------
# The folder loader (docs/tof-layout.md)
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Frame:
    """One frame file: ``name`` = path under ``frames/`` without suffix (e.g. ``5fps/000``)."""

    name: str
    path: Path
    fps: int | None

    @property
    def is_depth(self) -> bool:
        return self.path.suffix.lower() in _DEPTH_SUFFIXES

    def sidecar(self, kind: str, suffixes: Sequence[str]) -> Path | None:
        """``<stem>.<kind><suffix>`` beside the frame, the first that exists."""
        for suffix in suffixes:
            path = self.path.with_name(f"{self.path.stem}.{kind}{suffix}")
            if path.is_file():
                return path
        return None


class _Folder:
    """A user's frames: intrinsics, CAD model, frames/ and poses (docs/tof-layout.md)."""

    def __init__(self, ds: ToFDataset, root: Path) -> None:
        self.ds, self.root = ds, root
        if not root.is_dir():
            raise DatasetError(f"tof: root {root} is not a folder (expected intrinsics, cad.ply and frames/)")
        self.cad_path = _find_cad(root)
        self.cad = _read_cad(self.cad_path, ds.unit_scale)
        frames = _list_frames(root, ds.fps)
        self.intrinsics_path = next(
            (p for p in (root / "intrinsics.json", root / "intrinsics.txt") if p.is_file()), None
        )
        self.intrinsics, self.depth_scale = (None, 0.001)
        if self.intrinsics_path is not None:
            self.intrinsics, self.depth_scale = _read_intrinsics(self.intrinsics_path)
        elif any(f.is_depth for f in frames):
            raise DatasetError(
                f"{root / 'intrinsics.txt'}: not found, and the depth images in frames/ need it"
            )
        self.poses_path = root / "poses.txt"
        self.poses = _read_poses_txt(self.poses_path) if self.poses_path.is_file() else {}
        sizes = ds.target_sizes if isinstance(self.cad, Mesh) else (None,)
        self._keys: dict[str, tuple[_Frame, str, int | None]] = {}
        for frame in frames:
            for pose in ds.poses:
                for size in sizes:
                    parts = [frame.name] + ([pose] if ds.poses != ("camera",) else [])
                    parts += [str(size)] if len(sizes) > 1 else []
                    self._keys["-".join(parts)] = (frame, pose, size)

    def pair_ids(self) -> list[str]:
        return list(self._keys)

    def target(self, size: int | None) -> PointCloud:
        """The CAD cloud as given, or the CAD mesh sampled to ``size`` points (seeded by seed and size)."""
        if isinstance(self.cad, PointCloud):
            return self.cad
        assert size is not None
        points, normals = self.cad.sample(size, _seeded(self.ds.seed, 2, size))
        return PointCloud(points, normals)

    def load(self, pair_id: str) -> Pair:
        frame, pose, size = self._keys[pair_id]
        if frame.is_depth:
            cloud, index = self._read_depth(frame)
        else:
            cloud, index = read_cloud(frame.path, unit_scale=self.ds.unit_scale), None
        labels = self._read_labels(frame, len(cloud), index)
        if labels is not None:
            cloud = PointCloud(cloud.points, cloud.normals, cloud.colors, labels)
        T = self._pose(frame)
        if T is None and POSES[pose] is not None:
            raise PairLoadError(
                f"{frame.path}: pose preset {pose!r} needs the frame's pose ({self.poses_path.name} or "
                f"{frame.path.stem}.pose.txt)",
                path=str(frame.path),
            )
        meta = {"frame": frame.name, "fps": frame.fps, "kind": "depth" if frame.is_depth else "cloud"}
        if labels is not None:
            meta["n_object"] = int(np.count_nonzero(labels == LABEL_OBJECT))
        pair = _make_pair(pair_id, cloud, self.target(size), T, pose, meta)
        if index is None or self.intrinsics is None:
            return pair
        extras = {**pair.extras, "K": self.intrinsics.K, "image_shape": self.intrinsics.shape}
        return pair.replace(extras={**extras, "pixel_index": index})

    def _read_depth(self, frame: _Frame) -> tuple[PointCloud, np.ndarray]:
        """The back-projected camera-frame cloud of a depth frame and its (M,) flat pixel indices."""
        assert self.intrinsics is not None
        depth = _read_depth_image(frame.path, self.depth_scale)
        if depth.shape != self.intrinsics.shape:
            h, w = depth.shape
            raise PairLoadError(
                f"{frame.path}: depth image is {w}×{h} px, but {self.intrinsics_path} says "
                f"{self.intrinsics.width}×{self.intrinsics.height}",
                path=str(frame.path),
            )
        points, index = backproject(depth, self.intrinsics)
        if len(points) == 0:
            raise PairLoadError(f"{frame.path}: the depth image has no valid pixel", path=str(frame.path))
        return PointCloud(points), index

    def _read_labels(self, frame: _Frame, n: int, index: np.ndarray | None) -> np.ndarray | None:
        """Per-point labels from ``<stem>.labels.npy|png``: (H,W) for a depth frame, (N,) for a cloud."""
        path = frame.sidecar("labels", (".npy", ".png"))
        if path is None:
            return None
        try:
            labels = np.load(path, allow_pickle=False) if path.suffix == ".npy" else _read_png(path)
        except (OSError, ValueError, EOFError) as exc:
            raise PairLoadError(f"{path}: not a readable label array ({exc})", path=str(path)) from None
        expected = self.intrinsics.shape if index is not None and self.intrinsics else (n,)
        if labels.shape != expected or labels.dtype.kind not in "iub":
            raise PairLoadError(
                f"{path}: labels are {labels.dtype} {labels.shape}, expected {expected} integers",
                path=str(path),
            )
        return labels.ravel()[index] if index is not None else labels.ravel()

    def _pose(self, frame: _Frame) -> np.ndarray | None:
        path = frame.sidecar("pose", (".txt", ".npy"))
        if path is not None:
            T = rigid_transform(read_matrix(path), f"{path}", path=str(path))
        elif frame.name in self.poses:
            T = self.poses[frame.name]
        else:
            return None
        T = np.array(T)
        T[:3, 3] *= self.ds.unit_scale
        return T

    def input_hash(self) -> str:
        files = [self.cad_path, *(p for p in (self.intrinsics_path, self.poses_path) if p and p.is_file())]
        files += sorted(p for p in (self.root / "frames").rglob("*") if p.is_file())
        return hash_files(files)


def _find_cad(root: Path) -> Path:
    suffixes = (*CLOUD_SUFFIXES, *_MESH_SUFFIXES)
    for suffix in suffixes:
        path = root / f"{_CAD_STEM}{suffix}"
        if path.is_file():
            return path
    raise DatasetError(
        f"{root / 'cad.ply'}: CAD model not found (looked for cad{', cad'.join(suffixes)})",
        hint="put the CAD model or its point cloud (model frame) in the folder as cad.ply",
    )


def _read_cad(path: Path, unit_scale: float) -> PointCloud | Mesh:
    """A mesh (STL/OBJ/OFF, or a PLY with faces) to sample per target size, or a cloud used as it is."""
    suffix = path.suffix.lower()
    if suffix in _MESH_SUFFIXES or (suffix == ".ply" and _ply_has_faces(path)):
        mesh = o3d.io.read_triangle_mesh(str(path))
        triangles = np.asarray(mesh.triangles)
        if len(triangles) == 0:
            raise DatasetError(f"{path}: CAD mesh has no triangles (or cannot be read)")
        return Mesh(np.asarray(mesh.vertices) * unit_scale, triangles, np.zeros(len(triangles)))
    try:
        return read_cloud(path, unit_scale=unit_scale)
    except PairLoadError as exc:
        raise DatasetError(f"CAD model {exc.message}") from None


def _ply_has_faces(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(4096).split(b"end_header", 1)[0].decode("ascii", errors="replace")
    return any(
        line.split()[:2] == ["element", "face"] and line.split()[2:3] != ["0"] for line in head.splitlines()
    )


def _list_frames(root: Path, fps: tuple[int, ...] | None) -> list[_Frame]:
    folder = root / "frames"
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not found (expected a folder of depth images or clouds)")
    frames = []
    for path in sorted([*folder.glob("*"), *folder.glob("*/*")]):
        if not path.is_file() or path.suffix.lower() not in _FRAME_SUFFIXES or "." in path.stem:
            continue  # sidecars (<stem>.labels.npy, <stem>.pose.txt) carry a dot in their stem
        sub = path.parent.name if path.parent != folder else None
        match = _FPS_FOLDER.match(sub or "")
        rate = int(match.group(1)) if match else None
        if fps is not None and rate not in fps:
            continue
        name = path.relative_to(folder).with_suffix("").as_posix()
        frames.append(_Frame(name, path, rate))
    if not frames:
        which = "" if fps is None else f" at {','.join(map(str, fps))} fps"
        raise DatasetError(f"{folder}: holds no frames{which} ({', '.join(_FRAME_SUFFIXES)})")
    names = [f.name for f in frames]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise DatasetError(f"{folder}: frame {dup!r} exists in several formats")
    return frames


def _read_intrinsics(path: Path) -> tuple[Intrinsics, float]:
    """``intrinsics.txt`` (fx fy cx cy width height [depth_scale]) or ``.json``; DatasetError if bad."""
    try:
        if path.suffix == ".json":
            doc = json.loads(path.read_text())
            if "intrinsic_matrix" in doc:  # Open3D's PinholeCameraIntrinsic JSON: K column-major
                K = np.array(doc["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
                doc = {**doc, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
            values = [doc[k] for k in ("fx", "fy", "cx", "cy", "width", "height")]
            values.append(doc.get("depth_scale", 0.001))
        else:
            text = " ".join(line.split("#", 1)[0] for line in path.read_text().splitlines())
            values = [float(v) for v in text.replace(",", " ").split()]
            if len(values) not in (6, 7):
                raise ValueError(
                    f"holds {len(values)} numbers, expected fx fy cx cy width height [depth_scale]"
                )
            values += [0.001] if len(values) == 6 else []
        scale = float(values[6])
        if not np.isfinite(scale) or scale <= 0:
            raise ValueError(f"depth_scale must be > 0 metres per unit, got {scale}")
        return Intrinsics(*values[:6]), scale
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DatasetError(f"{path}: cannot be read as intrinsics ({exc})") from None


def _read_poses_txt(path: Path) -> dict[str, np.ndarray]:
    """Lines ``<frame name> <16 numbers>`` (row-major T_cad←camera); DatasetError naming the line."""
    poses = {}
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        words = line.split("#", 1)[0].replace(",", " ").split()
        if not words:
            continue
        try:
            values = [float(v) for v in words[1:]]
            if len(values) != 16:
                raise ValueError(f"has {len(values)} numbers after the frame name, expected 16")
            poses[words[0]] = rigid_transform(np.array(values).reshape(4, 4), f"{path} line {line_no}")
        except (ValueError, PairLoadError) as exc:
            raise DatasetError(f"{path} line {line_no}: {exc}") from None
    return poses


def _read_png(path: Path) -> np.ndarray:
    image = np.asarray(o3d.io.read_image(str(path)))
    if image.size == 0:
        raise PairLoadError(f"{path}: not a readable PNG image", path=str(path))
    return image


def _read_depth_image(path: Path, depth_scale: float) -> np.ndarray:
    """(H,W) z-depth in metres from a 16-bit PNG (× depth_scale) or a float NPY (metres)."""
    if path.suffix.lower() == ".png":
        raw = _read_png(path)
        if raw.ndim != 2 or raw.dtype.kind != "u":
            raise PairLoadError(
                f"{path}: expected a single-channel 16-bit depth PNG, got {raw.dtype} {raw.shape}",
                path=str(path),
            )
        return raw.astype(np.float64) * depth_scale
    try:
        depth = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise PairLoadError(f"{path}: not a readable .npy array ({exc})", path=str(path)) from None
    if depth.ndim != 2 or depth.dtype.kind not in "fiu":
        raise PairLoadError(
            f"{path}: expected an (H, W) depth array in metres, got {depth.dtype} {depth.shape}",
            path=str(path),
        )
    depth = depth.astype(np.float64)
    if np.any(depth < 0) or np.any(np.isinf(depth)):
        raise PairLoadError(
            f"{path}: depth holds negative or infinite values (use 0 or NaN for none)", path=str(path)
        )
    return depth
