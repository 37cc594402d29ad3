"""The ``sfm`` dataset: your own SfM reconstructions ("epochs") of one site, registered pairwise.

``root`` is a folder with an ``epochs.toml`` (or that file itself) listing the epochs; each names a model
— a COLMAP text folder, an OpenSfM ``reconstruction.json`` or a point cloud — and optionally its
transform T_common←epoch into a frame the epochs share, which gives ground truth. The layout is in
``docs/sfm-layout.md``. Every ordered pair (i ≠ j) is a pair: source = epoch j, target = epoch i, id
``f"{name_j}-to-{name_i}"``, ordered by target, then source (so the first pairs all register onto the
first epoch, as Surfside's Table III does). T_gt = inv(T_common←i) · T_common←j (target ← source) when both
epochs give a transform, else None.

Every model is parsed in ``__init__``, so a missing, corrupt or truncated model stops the run before any
job with one :class:`~regbench.errors.DatasetError` naming the file and what is wrong; the parsed clouds
are kept for :meth:`SfMDataset.load`. Camera poses (camera-to-world, metres, in each epoch's own frame)
go to ``pair.extras["source_cameras"]`` / ``["target_cameras"]``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Real
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Modality, RootedDataset, RootKind, hash_files, unit_to_metres
from regbench.datasets.io.sfm_models import FORMATS, SfMModel, read_model, read_transform
from regbench.errors import DatasetError, InvalidInputError, PairLoadError
from regbench.geometry import invert
from regbench.types import Pair

__all__ = ["INDEX_NAME", "SfMDataset"]

INDEX_NAME = "epochs.toml"
_TOP_KEYS = ("site", "description", "unit", "tau", "scale", "epochs")
_EPOCH_KEYS = ("name", "model", "format", "transform", "unit", "reconstruction")


@dataclass(frozen=True, eq=False)
class _Epoch:
    """One epoch as loaded: its model (metres) and T_common←epoch (4,4, metres) or None."""

    name: str
    model: SfMModel
    transform: np.ndarray | None
    files: tuple[Path, ...]


def _unit_scale(value: Any, where: str) -> float:
    """Metres per model unit: a unit name (``"mm"``) or a positive number (an SfM model's own scale)."""
    if isinstance(value, Real) and not isinstance(value, bool):
        if math.isfinite(value) and value > 0:
            return float(value)
        raise DatasetError(f"{where}: unit must be a unit name or a positive number, got {value!r}")
    if not isinstance(value, str):
        raise DatasetError(f"{where}: unit must be a unit name or a positive number, got {value!r}")
    try:
        return unit_to_metres(value, where=f"{where}: unit")
    except PairLoadError as exc:
        raise DatasetError(exc.message) from None


def _length(doc: dict[str, Any], key: str, where: str) -> float | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) or value <= 0:
        raise DatasetError(f"{where}: {key} must be a length > 0 in metres, got {value!r}")
    return float(value)


class SfMDataset(RootedDataset):
    """Every ordered pair of a site's epochs (module docstring).

    Args:
        root: a folder holding ``epochs.toml``, or the path of that file.
        pairs, points, seed: see :class:`~regbench.dataset.Dataset` (the runner subsamples to ``points``).
        unit: default unit of every model (a name or metres per model unit) unless the file sets one.

    Raises:
        DatasetError: from ``__init__`` for a missing or malformed ``epochs.toml``, fewer than two epochs,
            a repeated epoch name, or any model or transform that cannot be read.
    """

    name: ClassVar[str] = "sfm"
    modality: ClassVar[Modality] = "sfm"
    version: ClassVar[str] = "1"
    default_success: ClassVar[str] = "surfside"
    default_perturbation: ClassVar[str] = ""
    root_kind: ClassVar[RootKind] = "either"
    root_expects: ClassVar[str] = f"a folder with {INDEX_NAME}, or that file (see docs/sfm-layout.md)"

    def __init__(
        self,
        root: str | Path | None = None,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        unit: str | float = "m",
    ) -> None:
        super().__init__(root, pairs=pairs, points=points, seed=seed)
        assert self.root is not None
        self.index = self.root / INDEX_NAME if self.root.is_dir() else self.root
        if not self.index.is_file():
            raise DatasetError(
                f"{self.index}: not found (the sfm dataset needs {INDEX_NAME}, docs/sfm-layout.md)"
            )
        doc = self._read_index()
        self.unit = doc.get("unit", unit)
        default_scale = _unit_scale(self.unit, str(self.index))
        self.site = str(doc.get("site", self.index.parent.name))
        self._tau = _length(doc, "tau", str(self.index))
        self._scale = _length(doc, "scale", str(self.index))
        self._epochs = [self._epoch(k, e, default_scale) for k, e in enumerate(doc["epochs"], 1)]
        names = [e.name for e in self._epochs]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise DatasetError(f"{self.index}: epoch name {repeated[0]!r} appears more than once")
        ids = [
            (f"{src.name}-to-{tgt.name}", i, j)
            for i, tgt in enumerate(self._epochs)
            for j, src in enumerate(self._epochs)
            if i != j
        ]
        self._pairs = {pid: (i, j) for pid, i, j in (ids if pairs is None else ids[:pairs])}
        # Hashed now, with the bytes just parsed, so a later edit of a file cannot pass as these inputs.
        self._files = list(dict.fromkeys([self.index] + [f for e in self._epochs for f in e.files]))
        self._hash = hash_files(self._files)

    # -- reading epochs.toml ------------------------------------------------------------------------

    def _read_index(self) -> dict[str, Any]:
        try:
            doc = tomllib.loads(self.index.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{self.index}: cannot be read ({exc})") from exc
        except tomllib.TOMLDecodeError as exc:
            raise DatasetError(f"{self.index}: invalid TOML ({exc})") from exc
        unknown = sorted(set(doc) - set(_TOP_KEYS))
        if unknown:
            raise DatasetError(f"{self.index}: unknown key {unknown[0]!r}; known: {', '.join(_TOP_KEYS)}")
        epochs = doc.get("epochs")
        if not isinstance(epochs, list) or len(epochs) < 2 or not all(isinstance(e, dict) for e in epochs):
            raise DatasetError(f"{self.index}: needs at least two [[epochs]] tables (name, model, …)")
        return doc

    def _epoch(self, k: int, entry: dict[str, Any], default_scale: float) -> _Epoch:
        where = f"{self.index}: [[epochs]] {k}"
        unknown = sorted(set(entry) - set(_EPOCH_KEYS))
        if unknown:
            raise DatasetError(f"{where}: unknown key {unknown[0]!r}; known: {', '.join(_EPOCH_KEYS)}")
        name, model = entry.get("name"), entry.get("model")
        if not isinstance(name, str) or not name.strip():
            raise DatasetError(f"{where}: needs name = a non-empty string")
        where = f"{where} ({name})"
        if not isinstance(model, str) or not model:
            raise DatasetError(
                f"{where}: needs model = the path of a COLMAP folder, reconstruction.json or cloud"
            )
        fmt = entry.get("format")
        if fmt is not None and fmt not in FORMATS:
            raise DatasetError(f"{where}: format {fmt!r} is not one of {', '.join(FORMATS)}")
        rec = entry.get("reconstruction", 0)
        if isinstance(rec, bool) or not isinstance(rec, int) or rec < 0:
            raise DatasetError(f"{where}: reconstruction must be an index ≥ 0, got {rec!r}")
        scale = _unit_scale(entry["unit"], where) if "unit" in entry else default_scale
        path = Path(model).expanduser()
        path = path if path.is_absolute() else self.index.parent / path
        loaded = read_model(path, fmt, unit_scale=scale, reconstruction=rec)
        T, file = (None, None)
        if entry.get("transform") is not None:
            T, file = read_transform(
                entry["transform"], base=self.index.parent, where=f"{where}: transform", unit_scale=scale
            )
        files = loaded.files if file is None else (*loaded.files, file)
        return _Epoch(name.strip(), loaded, T, files)

    # -- Dataset API --------------------------------------------------------------------------------

    def pair_ids(self) -> Sequence[str]:
        return list(self._pairs)

    def epoch_names(self) -> list[str]:
        """The epochs' names, in file order."""
        return [e.name for e in self._epochs]

    def load(self, pair_id: str) -> Pair:
        """Pair ``"<source>-to-<target>"`` from the models parsed in ``__init__``."""
        if pair_id not in self._pairs:
            raise PairLoadError(f"{self.index.name}: no pair {pair_id!r}", field="pair_id")
        i, j = self._pairs[pair_id]
        tgt, src = self._epochs[i], self._epochs[j]
        T_gt = None
        if tgt.transform is not None and src.transform is not None:
            T_gt = invert(tgt.transform) @ src.transform
        meta = {
            "site": self.site,
            "source_epoch": src.name,
            "target_epoch": tgt.name,
            "source_format": src.model.format,
            "target_format": tgt.model.format,
            "n_source_cameras": len(src.model.cameras),
            "n_target_cameras": len(tgt.model.cameras),
        }
        extras = {"source_cameras": src.model.cameras, "target_cameras": tgt.model.cameras}
        try:
            return Pair(
                pair_id,
                src.model.points,
                tgt.model.points,
                T_gt=T_gt,
                scale=self._scale,
                meta=meta,
                extras=extras,
            )
        except InvalidInputError as exc:
            raise PairLoadError(f"{pair_id}: {exc.message}") from exc

    def default_tau(self) -> float | None:
        """The ``tau`` (metres) that ``epochs.toml`` declares, else None (SfM scale is the user's)."""
        return self._tau

    def input_files(self) -> Sequence[Path]:
        """``epochs.toml`` and every model and transform file it names, in order."""
        return self._files

    def input_hash(self) -> str:
        """sha256 over ``epochs.toml`` and every model and transform file, in order (taken on opening)."""
        return self._hash

    def options(self) -> dict[str, Any]:
        return {**super().options(), "root": str(self.index), "unit": self.unit}
