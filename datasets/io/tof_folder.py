"""A user's ToF frames in the layout of ``docs/tof-layout.md``: intrinsics, a CAD model, ``frames/`` and
optional poses; read as camera-frame views for the ``tof`` dataset."""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

from regbench.datasets.gen.satellite import Mesh
from regbench.datasets.gen.tof_camera import LABEL_OBJECT, Intrinsics, ToFView, backproject
from regbench.datasets.gen.tof_frames import seeded
from regbench.datasets.io.clouds import CLOUD_SUFFIXES, read_cloud
from regbench.datasets.io.matrices import read_matrix, rigid_transform
from regbench.datasets.io.npy import read_npy_array
from regbench.errors import DatasetError, PairLoadError
from regbench.types import PointCloud

_CAD_STEM = "cad"
_MESH_SUFFIXES = (".stl", ".obj", ".off")
_DEPTH_SUFFIXES = (".png", ".npy")
_FRAME_SUFFIXES = (*_DEPTH_SUFFIXES, ".ply", ".pcd")
_FPS_FOLDER = re.compile(r"^(\d+)\s*fps$", re.IGNORECASE)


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


class ToFFolder:
    """A user's frames: intrinsics, CAD model, frames/ and poses (docs/tof-layout.md).

    Args:
        root: the folder (checked to exist by the dataset).
        fps: keep only frames in ``frames/<fps>fps/`` of these rates (None: all frames).
        poses: the starting-pose presets each frame is paired under.
        target_sizes: points a mesh CAD model is sampled to (one pair per size); a cloud CAD is used as is.
        seed: seeds the sampling of a mesh CAD model.
        unit_scale: metres per unit of the CAD model, PLY/PCD frames and pose translations.

    Raises:
        DatasetError: for a missing CAD model, intrinsics that depth images need, no frames, or an
            unreadable ``poses.txt``.
    """

    def __init__(
        self,
        root: Path,
        *,
        fps: tuple[int, ...] | None,
        poses: Sequence[str],
        target_sizes: Sequence[int],
        seed: int,
        unit_scale: float,
    ) -> None:
        self.root, self.seed, self.unit_scale = root, seed, unit_scale
        self.cad_path = _find_cad(root)
        self.cad = _read_cad(self.cad_path, unit_scale)
        frames = _list_frames(root, fps)
        self.intrinsics_path = next(
            (p for p in (root / "intrinsics.json", root / "intrinsics.txt") if p.is_file()), None
        )
        self.intrinsics: Intrinsics | None = None
        self.depth_scale = 0.001
        if self.intrinsics_path is not None:
            self.intrinsics, self.depth_scale = _read_intrinsics(self.intrinsics_path)
        elif any(f.is_depth for f in frames):
            raise DatasetError(
                f"{root / 'intrinsics.txt'}: not found, and the depth images in frames/ need it"
            )
        self.poses_path = root / "poses.txt"
        self.poses = _read_poses_txt(self.poses_path) if self.poses_path.is_file() else {}
        sizes: Sequence[int | None] = target_sizes if isinstance(self.cad, Mesh) else (None,)
        self._keys: dict[str, tuple[_Frame, str, int | None]] = {}
        for frame in frames:
            for pose in poses:
                for size in sizes:
                    parts = [frame.name] + ([pose] if tuple(poses) != ("camera",) else [])
                    parts += [str(size)] if len(sizes) > 1 else []
                    self._keys["-".join(parts)] = (frame, pose, size)

    def pair_ids(self) -> list[str]:
        return list(self._keys)

    def pose_source(self) -> str:
        """Where a frame's pose would come from, for messages."""
        return f"{self.poses_path.name} or <frame>.pose.txt"

    def target(self, size: int | None) -> PointCloud:
        """The CAD cloud as given, or the CAD mesh sampled to ``size`` points (seeded by seed and size)."""
        if isinstance(self.cad, PointCloud):
            return self.cad
        assert size is not None
        points, normals = self.cad.sample(size, seeded(self.seed, 2, size))
        return PointCloud(points, normals)

    def view(self, pair_id: str) -> ToFView:
        """Read the pair's frame: a depth image back-projected, or a cloud; labels and pose when given."""
        frame, pose, size = self._keys[pair_id]
        if frame.is_depth:
            cloud, index = self._read_depth(frame)
        else:
            cloud, index = read_cloud(frame.path, unit_scale=self.unit_scale), None
        labels = self._read_labels(frame, len(cloud), index)
        if labels is not None:
            cloud = PointCloud(cloud.points, cloud.normals, cloud.colors, labels, cloud.attributes)
        meta = {"frame": frame.name, "fps": frame.fps, "kind": "depth" if frame.is_depth else "cloud"}
        if labels is not None:
            meta["n_object"] = int(np.count_nonzero(labels == LABEL_OBJECT))
        extras = {}
        if index is not None and self.intrinsics is not None:
            extras = {"K": self.intrinsics.K, "image_shape": self.intrinsics.shape, "pixel_index": index}
        return ToFView(cloud, self.target(size), self._pose(frame), pose, meta, extras, frame.path)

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
        labels = read_npy_array(path) if path.suffix == ".npy" else _read_png(path)
        expected = self.intrinsics.shape if index is not None and self.intrinsics else (n,)
        if labels.shape != expected or labels.dtype.kind not in "iub":
            raise PairLoadError(
                f"{path}: labels are {labels.dtype} {labels.shape}, expected {expected} integers",
                path=str(path),
            )
        return labels.ravel()[index] if index is not None else labels.ravel()

    def _pose(self, frame: _Frame) -> np.ndarray | None:
        """T_model←camera of the frame in metres, from its sidecar or ``poses.txt``; None when neither."""
        path = frame.sidecar("pose", (".txt", ".npy"))
        if path is not None:
            T = rigid_transform(read_matrix(path), f"{path}", path=str(path))
        elif frame.name in self.poses:
            T = self.poses[frame.name]
        else:
            return None
        T = np.array(T)
        T[:3, 3] *= self.unit_scale
        return T

    def files(self) -> list[Path]:
        """Every input file, in a stable order (for the input hash)."""
        files = [self.cad_path, *(p for p in (self.intrinsics_path, self.poses_path) if p and p.is_file())]
        return files + sorted(p for p in (self.root / "frames").rglob("*") if p.is_file())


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
    """Whether the PLY header declares a non-empty ``face`` element (reads only the first 4 KiB)."""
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
    depth = read_npy_array(path)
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
