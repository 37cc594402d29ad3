"""The core vocabulary: point clouds, pairs, registration results and output records.

One transform convention everywhere: a 4×4 float64 matrix that maps **source** coordinates into
**target** coordinates, ``x_t = R x_s + t``. Lengths are metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from regbench.errors import InvalidInputError
from regbench.geometry import Normalizer, as_rigid_transform, rotate_vectors, transform_points
from regbench.rgbd import RGBDFrame

Status = Literal["ok", "failed", "timeout", "skipped"]
Scalar = str | int | float | bool | None


def _frozen_array(
    value: Any, field_name: str, *, dtype: Any, columns: int | None, rows: int | None
) -> np.ndarray:
    """Validate an array field and return a read-only copy; errors name ``field_name``."""
    try:
        arr = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(
            f"{field_name}: cannot be read as a {np.dtype(dtype).name} array ({exc})"
        ) from exc
    if columns is not None:
        if arr.ndim == 1 and arr.size == 0:
            arr = arr.reshape(0, columns)
        if arr.ndim != 2 or arr.shape[1] != columns:
            raise InvalidInputError(f"{field_name}: has shape {arr.shape}, expected (N, {columns})")
    elif arr.ndim != 1:
        raise InvalidInputError(f"{field_name}: has shape {arr.shape}, expected (N,)")
    if rows is not None and arr.shape[0] != rows:
        raise InvalidInputError(f"{field_name}: has {arr.shape[0]} rows, but the cloud has {rows} points")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr).all(axis=-1) if arr.ndim == 2 else ~np.isfinite(arr)))
        raise InvalidInputError(f"{field_name}: {bad} rows hold NaN or infinite values")
    arr.setflags(write=False)
    return arr


#: The attribute holding per-point unit quaternions (w, x, y, z), which a rigid transform rotates.
ROTATION_ATTRIBUTE = "rotation"
#: Attributes holding lengths in metres (a 3DGS export's per-axis Gaussian ``scale``), which a change of
#: length unit scales like the coordinates (:meth:`PointCloud.normalized`). In a 3DGS file they are log
#: scales: dividing coordinates by s shifts those by −log s.
LENGTH_ATTRIBUTES: tuple[str, ...] = ("scale",)


class AttributeTable(Mapping[str, np.ndarray]):
    """A read-only, picklable mapping name → per-point array (what :attr:`PointCloud.attributes` holds)."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, np.ndarray] | None = None) -> None:
        self._data = dict(data or {})

    def __getitem__(self, key: str) -> np.ndarray:
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __repr__(self) -> str:
        shapes = ", ".join(f"{k}: {v.dtype.name}{list(v.shape)}" for k, v in self._data.items())
        return f"AttributeTable({{{shapes}}})"

    def __reduce__(self):
        return (AttributeTable, (self._data,))

    __hash__ = object.__hash__  # immutable: the empty table can be a dataclass default


def _frozen_attributes(value: Mapping[str, Any] | None, rows: int) -> Mapping[str, np.ndarray]:
    """A read-only mapping name → (N,) or (N,k) array (float64, or int64 for integer/bool input)."""
    if not value:
        return _NO_ATTRIBUTES
    if not isinstance(value, Mapping):
        raise InvalidInputError(f"attributes: must be a mapping name → array, got {type(value).__name__}")
    out: dict[str, np.ndarray] = {}
    for name, arr in value.items():
        if not isinstance(name, str) or not name:
            raise InvalidInputError(f"attributes: names must be non-empty strings, got {name!r}")
        raw = np.asarray(arr)
        dtype = np.int64 if raw.dtype.kind in "iub" else np.float64
        if raw.ndim not in (1, 2):
            raise InvalidInputError(f"attributes[{name!r}]: has shape {raw.shape}, expected (N,) or (N, k)")
        if len(raw) != rows:
            raise InvalidInputError(
                f"attributes[{name!r}]: has {len(raw)} rows, but the cloud has {rows} points"
            )
        if isinstance(arr, np.ndarray) and not arr.flags.writeable and arr.dtype == dtype:
            out[name] = arr  # already frozen (another cloud's, or a fresh selection): share, do not copy
            continue
        columns = raw.shape[1] if raw.ndim == 2 else None
        out[name] = _frozen_array(raw, f"attributes[{name!r}]", dtype=dtype, columns=columns, rows=rows)
    return AttributeTable(out)


def _readonly_rows(a: np.ndarray) -> np.ndarray:
    """A freshly built array marked read-only, so that a new cloud shares it instead of copying."""
    a.setflags(write=False)
    return a


_NO_ATTRIBUTES = AttributeTable()


def _quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (4,) or (N,4) quaternions (w, x, y, z), broadcast."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=np.float64), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _rotation_quaternion(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a 3×3 rotation (Shepperd's branch on the largest term)."""
    t = np.trace(R)
    if t > 0:
        w = np.sqrt(1.0 + t) / 2
        q = [w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        r = np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / (2 * r)
        q[1 + i], q[1 + j], q[1 + k] = r / 2, (R[j, i] + R[i, j]) / (2 * r), (R[k, i] + R[i, k]) / (2 * r)
    return np.asarray(q, dtype=np.float64)


@dataclass(frozen=True, eq=False)
class PointCloud:
    """An immutable point cloud.

    Attributes:
        points: (N,3) float64 positions in metres. N may be 0 (an empty crop); registrars reject it.
        normals: optional (N,3) float64 unit normals.
        colors: optional (N,3) float64 RGB in [0, 1].
        labels: optional (N,) int64 per-point labels (e.g. 1 = object, 0 = clutter).
        attributes: a typed per-point table, name → read-only (N,) or (N,k) array (float64, or int64 for
            integer input), e.g. a 3DGS export's ``opacity``, ``scale``, ``rotation``, ``f_dc`` or the
            ground-truth ``gs_class`` of ``gs-scenes``. Every method that keeps points keeps their rows;
            :meth:`transformed` rotates the quaternions of :data:`ROTATION_ATTRIBUTE` and leaves the rest
            (frame-free quantities) as they are.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    labels: np.ndarray | None = None
    attributes: Mapping[str, np.ndarray] = field(default=_NO_ATTRIBUTES)

    def __post_init__(self) -> None:
        pts = _frozen_array(self.points, "points", dtype=np.float64, columns=3, rows=None)
        object.__setattr__(self, "points", pts)
        n = len(pts)
        if self.normals is not None:
            object.__setattr__(
                self, "normals", _frozen_array(self.normals, "normals", dtype=np.float64, columns=3, rows=n)
            )
        if self.colors is not None:
            colors = _frozen_array(self.colors, "colors", dtype=np.float64, columns=3, rows=n)
            if colors.size and (colors.min() < 0.0 or colors.max() > 1.0):
                raise InvalidInputError("colors: values must lie in [0, 1]")
            object.__setattr__(self, "colors", colors)
        if self.labels is not None:
            object.__setattr__(
                self, "labels", _frozen_array(self.labels, "labels", dtype=np.int64, columns=None, rows=n)
            )
        object.__setattr__(self, "attributes", _frozen_attributes(self.attributes, n))

    def __len__(self) -> int:
        return len(self.points)

    def transformed(self, T: np.ndarray) -> PointCloud:
        """This cloud with a 4×4 transform applied to points (and its rotation to normals)."""
        normals = None if self.normals is None else rotate_vectors(T, self.normals)
        attributes = self.attributes
        quats = attributes.get(ROTATION_ATTRIBUTE)
        if quats is not None and quats.ndim == 2 and quats.shape[1] == 4:
            q = _rotation_quaternion(np.asarray(T, dtype=np.float64)[:3, :3])
            attributes = {**attributes, ROTATION_ATTRIBUTE: _readonly_rows(_quaternion_product(q, quats))}
        return PointCloud(transform_points(T, self.points), normals, self.colors, self.labels, attributes)

    def subset(self, index: np.ndarray) -> PointCloud:
        """The points selected by an integer index or boolean mask, with their attributes."""

        def pick(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[index]

        attributes = {k: _readonly_rows(v[index]) for k, v in self.attributes.items()}
        return PointCloud(
            self.points[index], pick(self.normals), pick(self.colors), pick(self.labels), attributes
        )

    def with_points(self, points: np.ndarray) -> PointCloud:
        """The same attributes on moved points (e.g. after noise); (N,3) with the same N."""
        return PointCloud(points, self.normals, self.colors, self.labels, self.attributes)

    def normalized(self, norm: Normalizer) -> PointCloud:
        """This cloud in ``norm``'s units: points (x − c)/s, and every :data:`LENGTH_ATTRIBUTES` attribute
        divided by s; directions (normals, rotations) and colours as they are."""
        attributes = {
            k: v / norm.scale if k in LENGTH_ATTRIBUTES and v.dtype.kind == "f" else v
            for k, v in self.attributes.items()
        }
        return PointCloud(norm.points(self.points), self.normals, self.colors, self.labels, attributes)

    def without_normals(self) -> PointCloud:
        """A copy without normals (moved or noisy points invalidate them)."""
        return PointCloud(self.points, None, self.colors, self.labels, self.attributes)

    def with_attributes(self, **attributes: np.ndarray | None) -> PointCloud:
        """A copy with attributes added or replaced (``None`` removes one); each (N,) or (N,k)."""
        table = {**self.attributes, **attributes}
        table = {k: v for k, v in table.items() if v is not None}
        return PointCloud(self.points, self.normals, self.colors, self.labels, table)

    def bbox_extent(self) -> float:
        """Largest axis-aligned bounding-box side in metres (0 for an empty cloud)."""
        if len(self) == 0:
            return 0.0
        return float((self.points.max(axis=0) - self.points.min(axis=0)).max())


@dataclass(frozen=True, eq=False)
class Pair:
    """A registration problem: align ``source`` onto ``target``.

    Attributes:
        pair_id: stable identifier, unique within the dataset version.
        source, target: the two clouds, each in its own coordinates (metres).
        T_gt: optional ground truth 4×4, target ← source. ``None`` on real data without GT.
        T_init: the initial estimate the dataset provides (identity when it provides none).
        scale: normalisation length in metres for normalised errors; defaults to the target's largest
            bounding-box extent.
        meta: flat scalar facts (scene, sensor, overlap, ``perturb:*`` values).
        extras: structured facts that are not flat scalars (camera poses, intrinsics, information matrices).
        source_rgbd, target_rgbd: the RGB-D frames the clouds were back-projected from, when the dataset
            has them (both or neither). Registrars that declare ``needs_rgbd`` receive them; preprocessing
            leaves them as loaded, a rigid perturbation moves them with the source, and perturbations that
            change a cloud otherwise (noise, outliers, crops) drop them.
    """

    pair_id: str
    source: PointCloud
    target: PointCloud
    T_gt: np.ndarray | None = None
    T_init: np.ndarray | None = None
    scale: float | None = None
    meta: Mapping[str, Scalar] = field(default_factory=dict)
    extras: Mapping[str, Any] = field(default_factory=dict)
    source_rgbd: RGBDFrame | None = None
    target_rgbd: RGBDFrame | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.pair_id, str) or not self.pair_id:
            raise InvalidInputError("pair_id: must be a non-empty string")
        for name in ("source", "target"):
            if not isinstance(getattr(self, name), PointCloud):
                raise InvalidInputError(f"{self.pair_id}: {name} must be a PointCloud")
        for name in ("source_rgbd", "target_rgbd"):
            frame = getattr(self, name)
            if frame is not None and not isinstance(frame, RGBDFrame):
                raise InvalidInputError(f"{self.pair_id}: {name} must be an RGBDFrame or None")
        if (self.source_rgbd is None) != (self.target_rgbd is None):
            raise InvalidInputError(
                f"{self.pair_id}: give both RGB-D frames (source_rgbd, target_rgbd) or neither"
            )
        if self.T_gt is not None:
            object.__setattr__(
                self, "T_gt", _readonly(as_rigid_transform(self.T_gt, f"{self.pair_id}: T_gt"))
            )
        T_init = np.eye(4) if self.T_init is None else self.T_init
        object.__setattr__(self, "T_init", _readonly(as_rigid_transform(T_init, f"{self.pair_id}: T_init")))
        scale = self.scale if self.scale is not None else self.target.bbox_extent()
        if not np.isfinite(scale) or scale < 0:
            raise InvalidInputError(f"{self.pair_id}: scale must be a finite length ≥ 0, got {scale}")
        object.__setattr__(self, "scale", float(scale))
        for key, value in self.meta.items():
            if not isinstance(value, str | int | float | bool) and value is not None:
                raise InvalidInputError(
                    f"{self.pair_id}: meta[{key!r}] must be a scalar, got {type(value).__name__}"
                )
        object.__setattr__(self, "meta", dict(self.meta))
        object.__setattr__(self, "extras", dict(self.extras))

    @property
    def has_rgbd(self) -> bool:
        """Both RGB-D frames are present."""
        return self.source_rgbd is not None and self.target_rgbd is not None

    def replace(self, **changes: Any) -> Pair:
        """A copy with some fields changed (``meta`` merged, not replaced; frames kept unless given)."""
        fields = {
            "pair_id": self.pair_id,
            "source": self.source,
            "target": self.target,
            "T_gt": self.T_gt,
            "T_init": self.T_init,
            "scale": self.scale,
            "meta": dict(self.meta),
            "extras": dict(self.extras),
            "source_rgbd": self.source_rgbd,
            "target_rgbd": self.target_rgbd,
        }
        meta = changes.pop("meta", None)
        fields.update(changes)
        if meta:
            fields["meta"] = {**fields["meta"], **meta}
        return Pair(**fields)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass
class Result:
    """What a registrar returns for one pair.

    Attributes:
        T: estimated 4×4 float64 transform, target ← source.
        converged: the method's own convergence flag.
        iterations: iterations used, when the method iterates.
        diagnostics: flat JSON-able extras (fitness, inlier counts, estimated scale…).
        stage_times: seconds per internal stage (e.g. ``{"features": 0.1}``), optional.
        values: per-record numbers the tables report (e.g. a confidence), each declared with its unit
            and direction in ``RegistrarInfo.values``; stored as metric rows of the record.
    """

    T: np.ndarray
    converged: bool = True
    iterations: int | None = None
    diagnostics: dict[str, Scalar] = field(default_factory=dict)
    stage_times: dict[str, float] = field(default_factory=dict)
    values: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class MetricValue:
    """One row of the long metrics table: ``metric`` of a record, at ``param`` (e.g. τ) when it has one.

    ``direction`` (``lower`` / ``higher``) is set on a registrar's declared value only: the store keeps it
    once per metric name, so reports know the value and which way is better.
    """

    metric: str
    value: float
    unit: str
    param: float | None = None
    direction: str | None = None


@dataclass
class Record:
    """One output row: a registrar on one pair under one perturbation cell and repeat.

    Transforms are stored (initial, estimated, ground truth) so any metric can be recomputed later.
    Success is never stored: it is derived at report time from the metrics.
    """

    job_key: str
    registrar_label: str
    registrar_name: str
    registrar_params: dict[str, Any]
    dataset: str
    dataset_version: str
    input_hash: str
    pair_id: str
    cell: str
    repeat: int
    seed: int
    status: Status
    preprocess: str = ""
    perturbation: dict[str, Scalar] = field(default_factory=dict)
    error_type: str | None = None
    error_message: str | None = None
    T_init: np.ndarray | None = None
    T_est: np.ndarray | None = None
    T_gt: np.ndarray | None = None
    scale: float | None = None
    n_source: int | None = None
    n_target: int | None = None
    converged: bool | None = None
    iterations: int | None = None
    time_setup_s: float | None = None
    time_register_s: float | None = None
    time_preprocess_s: float | None = None
    stage_times: dict[str, float] = field(default_factory=dict)
    diagnostics: dict[str, Scalar] = field(default_factory=dict)
    meta: dict[str, Scalar] = field(default_factory=dict)
    threads: int | None = None
    device: str = "cpu"
    metrics: list[MetricValue] = field(default_factory=list)
