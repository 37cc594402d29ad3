"""The core vocabulary: point clouds, pairs, registration results and output records.

One transform convention everywhere: a 4×4 float64 matrix that maps **source** coordinates into
**target** coordinates, ``x_t = R x_s + t``. Lengths are metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from regbench.cloud import PointCloud
from regbench.errors import InvalidInputError
from regbench.geometry import as_rigid_transform
from regbench.rgbd import RGBDFrame

Status = Literal["ok", "failed", "timeout", "skipped"]
Scalar = str | int | float | bool | None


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
