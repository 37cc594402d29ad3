"""A generic pair list: your own clouds (PLY/PCD/XYZ/NPY) plus optional 4×4 ground truth and initial poses.

The list is a CSV file (header row ``source,target`` plus optional ``pair_id,gt,init,unit,scale``) or a
TOML file (optional top-level ``unit = "mm"``, then ``[[pairs]]`` tables with the same keys). Paths are
relative to the list file's folder. ``gt``/``init`` are target ← source, given inline (16 numbers; in TOML
also a 4×4 nested list) or as the path of a text file with 16 numbers. Every length in a row — points,
the translations of ``gt``/``init`` and ``scale`` — is in that row's ``unit`` (default: the list's, else
the ``unit`` option) and converted to metres on load.

Example ``pairs.csv``::

    source,target,gt,unit
    scans/a.ply,scans/b.ply,gt/a_to_b.txt,mm
    scans/c.pcd,scans/d.pcd,1 0 0 0  0 1 0 0  0 0 1 0  0 0 0 1,
"""

from __future__ import annotations

import csv
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Modality, RootedDataset, RootKind, unit_to_metres
from regbench.datasets.io.clouds import read_cloud
from regbench.datasets.io.matrices import GT_ROUNDING_TOL, read_matrix, rigid_transform
from regbench.errors import DatasetError, InvalidInputError, PairLoadError
from regbench.types import Pair

__all__ = ["FilesDataset"]

_REQUIRED = ("source", "target")
_OPTIONAL = ("pair_id", "gt", "init", "unit", "scale")
_TOML_TOP = ("unit", "pairs", "description")
#: An initial pose is only a starting point: accept rotations rounded to ~3 decimals (re-orthonormalised).
_INIT_TOL = 1e-2


@dataclass(frozen=True)
class _Row:
    """One entry of the list, as written; validated lazily by :meth:`FilesDataset.load`.

    Attributes:
        where: how messages name the row, e.g. ``"pairs.csv row 3 (line 4)"``.
        values: the row's cells by column (``None`` where empty); TOML values keep their types.
        problem: a defect found while reading the list (e.g. extra cells), reported on load.
    """

    where: str
    pair_id: str
    values: dict[str, Any]
    problem: str | None = None


class FilesDataset(RootedDataset):
    """Pairs listed in a CSV or TOML file.

    Args:
        root: the pair list (``.csv`` or ``.toml``).
        pairs, points, seed: see :class:`~regbench.dataset.Dataset`.
        unit: default length unit of the clouds and matrices when neither the row nor the list names one.

    Raises:
        DatasetError: from ``__init__`` when the list is missing, unreadable, lacks a ``source``/``target``
            column, has unknown columns, lists no pairs or repeats a pair id.
    """

    name: ClassVar[str] = "files"
    modality: ClassVar[Modality] = "generic"
    default_success: ClassVar[str] = "3dmatch"
    default_perturbation: ClassVar[str] = ""
    root_kind: ClassVar[RootKind] = "file"
    root_expects: ClassVar[str] = "a pair list (.csv or .toml)"

    def __init__(
        self,
        root: str | Path | None = None,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        unit: str = "m",
    ) -> None:
        super().__init__(root, pairs=pairs, points=points, seed=seed)
        assert self.root is not None
        self.unit = unit
        try:
            unit_to_metres(unit, where="unit")
        except PairLoadError as exc:
            raise DatasetError(f"files: {exc.message}") from None
        rows, list_unit = _read_list(self.root)
        if list_unit is not None:
            self.unit = list_unit
        _check_unique(self.root, rows)
        self._rows = rows[:pairs] if pairs is not None else rows
        self._by_id = {row.pair_id: row for row in self._rows}

    # -- Dataset API ----------------------------------------------------------------------------------

    def pair_ids(self) -> Sequence[str]:
        return [row.pair_id for row in self._rows]

    def load(self, pair_id: str) -> Pair:
        """Read one row's clouds and matrices.

        Raises:
            PairLoadError: ``"<list> row <k>: <file or field>: <what is wrong>"``.
        """
        row = self._by_id.get(pair_id)
        if row is None:
            raise PairLoadError(f"{self.root.name}: no pair {pair_id!r}", field="pair_id")
        try:
            return self._load_row(row)
        except PairLoadError as exc:
            raise PairLoadError(
                f"{row.where}: {exc.message}", path=exc.path, field=exc.field, hint=exc.hint
            ) from exc

    def input_files(self) -> Sequence[Path]:
        """The list file and every cloud/matrix file it references (missing ones hash as missing)."""
        paths = [self.root]
        for row in self._rows:
            for key in ("source", "target"):
                if isinstance(row.values.get(key), str):
                    paths.append(self._path(row.values[key]))
            for key in ("gt", "init"):
                path = self._matrix_path(row.values.get(key))
                if path is not None:
                    paths.append(path)
        return paths

    def options(self) -> dict[str, Any]:
        return {**super().options(), "unit": self.unit}

    # -- one row --------------------------------------------------------------------------------------

    def _load_row(self, row: _Row) -> Pair:
        if row.problem:
            raise PairLoadError(row.problem)
        unit = row.values.get("unit") or self.unit
        if not isinstance(unit, str):
            raise PairLoadError(f"unit: must be a string, got {unit!r}", field="unit")
        factor = unit_to_metres(unit, where="unit")
        source = read_cloud(self._cloud_path(row, "source"), unit_scale=factor)
        target = read_cloud(self._cloud_path(row, "target"), unit_scale=factor)
        T_gt = self._transform(row, "gt", factor)
        T_init = self._transform(row, "init", factor, tol=_INIT_TOL)
        scale = _scale(row.values.get("scale"), factor)
        meta = {
            "source_file": str(row.values["source"]),
            "target_file": str(row.values["target"]),
            "unit": unit,
        }
        try:
            return Pair(row.pair_id, source, target, T_gt=T_gt, T_init=T_init, scale=scale, meta=meta)
        except InvalidInputError as exc:
            raise PairLoadError(exc.message) from exc

    def _path(self, value: str) -> Path:
        path = Path(value).expanduser()
        return path if path.is_absolute() else self.root.parent / path

    def _cloud_path(self, row: _Row, key: str) -> Path:
        value = row.values.get(key)
        if not isinstance(value, str) or not value:
            raise PairLoadError(f"{key}: no cloud file given", field=key)
        return self._path(value)

    def _matrix_path(self, value: Any) -> Path | None:
        """The file a ``gt``/``init`` value names, or None when it is absent or inline numbers."""
        if not isinstance(value, str) or _inline_numbers(value) is not None:
            return None
        return self._path(value)

    def _transform(
        self, row: _Row, key: str, factor: float, *, tol: float = GT_ROUNDING_TOL
    ) -> np.ndarray | None:
        """The row's ``gt``/``init`` as a rigid 4×4 in metres, or None when absent.

        Rounding-level defects (≤ ``tol``) are re-orthonormalised; anything else raises naming the field.
        """
        value = row.values.get(key)
        if value is None:
            return None
        path = self._matrix_path(value)
        if path is not None:
            matrix = read_matrix(path)
        elif isinstance(value, str):
            matrix = _inline_numbers(value)
        else:
            matrix = value
        where = key if path is None else f"{key} ({path})"
        M = _as_matrix(matrix, where)
        M[:3, 3] *= factor  # only the translation carries a length
        return rigid_transform(M, where, tol=tol, path=None if path is None else str(path))


# ------------------------------------------------------------------------------------------------------
# Reading the list
# ------------------------------------------------------------------------------------------------------


def _read_list(path: Path) -> tuple[list[_Row], str | None]:
    """The rows of a pair list and its own default unit (TOML only)."""
    suffix = path.suffix.lower()
    if suffix == ".csv":
        rows, unit = _read_csv(path), None
    elif suffix == ".toml":
        rows, unit = _read_toml(path)
    else:
        raise DatasetError(f"{path}: a pair list must be .csv or .toml, not {suffix!r}")
    if not rows:
        raise DatasetError(f"{path}: lists no pairs")
    return rows, unit


def _read_csv(path: Path) -> list[_Row]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise DatasetError(f"{path}: is empty; expected a header row with source,target")
            columns = _check_columns(path, [h.strip().lower() for h in header])
            rows = []
            for cells in reader:
                if not any(c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
                    continue
                where = f"{path.name} row {len(rows) + 1} (line {reader.line_num})"
                rows.append(_csv_row(where, len(rows) + 1, columns, cells))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{path}: cannot be read as CSV ({exc})") from exc
    return rows


def _csv_row(where: str, number: int, columns: list[str], cells: list[str]) -> _Row:
    values: dict[str, Any] = {c: None for c in (*_REQUIRED, *_OPTIONAL)}
    for column, cell in zip(columns, cells, strict=False):
        values[column] = cell.strip() or None
    problem = None
    if len(cells) > len(columns):
        problem = f"has {len(cells)} cells, the header has {len(columns)} columns"
    return _Row(where, _pair_id(number, values), values, problem)


def _check_columns(path: Path, columns: list[str]) -> list[str]:
    missing = [c for c in _REQUIRED if c not in columns]
    if missing:
        raise DatasetError(
            f"{path}: the header lacks column(s) {', '.join(missing)} (found: {', '.join(columns)})"
        )
    unknown = [c for c in columns if c not in (*_REQUIRED, *_OPTIONAL)]
    if unknown:
        known = ", ".join((*_REQUIRED, *_OPTIONAL))
        raise DatasetError(f"{path}: unknown column(s) {', '.join(unknown)} (known: {known})")
    if len(set(columns)) != len(columns):
        raise DatasetError(f"{path}: the header repeats a column")
    return columns


def _read_toml(path: Path) -> tuple[list[_Row], str | None]:
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise DatasetError(f"{path}: cannot be read as TOML ({exc})") from exc
    unknown = [k for k in doc if k not in _TOML_TOP]
    if unknown:
        raise DatasetError(
            f"{path}: unknown top-level key(s) {', '.join(unknown)} (known: {', '.join(_TOML_TOP)})"
        )
    unit = doc.get("unit")
    if unit is not None and not isinstance(unit, str):
        raise DatasetError(f'{path}: unit must be a string like "mm", got {unit!r}')
    if unit is not None:
        try:
            unit_to_metres(unit, where="unit")
        except PairLoadError as exc:
            raise DatasetError(f"{path}: {exc.message}") from None
    tables = doc.get("pairs", [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise DatasetError(f"{path}: 'pairs' must be an array of tables ([[pairs]])")
    rows = []
    for number, table in enumerate(tables, start=1):
        bad = [k for k in table if k not in (*_REQUIRED, *_OPTIONAL)]
        if bad:
            raise DatasetError(f"{path}: pair {number}: unknown key(s) {', '.join(bad)}")
        values = {c: table.get(c) for c in (*_REQUIRED, *_OPTIONAL)}
        rows.append(_Row(f"{path.name} pair {number}", _pair_id(number, values), values))
    return rows, unit


def _pair_id(number: int, values: dict[str, Any]) -> str:
    """The row's own ``pair_id``, else ``f"{row:03d}-{source stem}-{target stem}"`` (rows count from 1)."""
    given = values.get("pair_id")
    if given not in (None, ""):
        return str(given)
    stems = [Path(v).stem if isinstance(v, str) else "" for v in (values["source"], values["target"])]
    return f"{number:03d}-{stems[0]}-{stems[1]}"


def _check_unique(path: Path, rows: list[_Row]) -> None:
    seen: dict[str, str] = {}
    for row in rows:
        if row.pair_id in seen:
            raise DatasetError(
                f"{path}: pair id {row.pair_id!r} is used by {seen[row.pair_id]} and {row.where}"
            )
        seen[row.pair_id] = row.where


# ------------------------------------------------------------------------------------------------------
# Cell values
# ------------------------------------------------------------------------------------------------------


def _inline_numbers(text: str) -> list[float] | None:
    """The numbers of an inline matrix cell, or None when the cell is not all numbers (then it is a path)."""
    tokens = text.replace(",", " ").replace(";", " ").split()
    try:
        return [float(t) for t in tokens]
    except ValueError:
        return None


def _as_matrix(value: Any, key: str) -> np.ndarray:
    """A (4,4) float64 copy of 16 numbers, a flat 16-list or a 4×4 nested list; errors name ``key``."""
    try:
        M = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PairLoadError(f"{key}: not a numeric matrix", field=key) from None
    if M.shape == (16,):
        M = M.reshape(4, 4)
    if M.shape != (4, 4):
        raise PairLoadError(
            f"{key}: holds {M.size} numbers in shape {M.shape}, expected 16 (a 4×4 matrix)", field=key
        )
    return M


def _scale(value: Any, factor: float) -> float | None:
    """The row's normalisation length in metres (given in the row's unit), or None."""
    if value is None:
        return None
    try:
        scale = float(value)
    except (TypeError, ValueError):
        raise PairLoadError(f"scale: {value!r} is not a number", field="scale") from None
    if not np.isfinite(scale) or scale <= 0:
        raise PairLoadError(f"scale: must be a positive length, got {value!r}", field="scale")
    return scale * factor
