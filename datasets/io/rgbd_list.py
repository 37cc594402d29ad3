"""A user's own RGB-D pairs listed in a CSV or TOML file (the ``rgbd`` dataset's ``list`` layout).

Columns / keys per pair: ``source_color, source_depth, target_color, target_depth`` (paths relative to the
list file), ``fx, fy, cx, cy`` (pixels, of the depth images), ``depth_scale`` (metres per stored unit),
optional ``pair_id``, ``gt`` and ``init`` (target ← source in metres, 16 inline numbers, a 4×4 TOML array or
the path of a text / ``.npy`` matrix). In TOML, top-level ``fx, fy, cx, cy, depth_scale`` are the defaults of
every ``[[pairs]]`` table. Example ``frames.csv``::

    source_color,source_depth,target_color,target_depth,fx,fy,cx,cy,depth_scale,gt
    a/rgb.png,a/depth.png,b/rgb.png,b/depth.png,525,525,319.5,239.5,0.001,gt/a_to_b.txt
"""

from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regbench.datasets.io.matrices import read_matrix, rigid_transform
from regbench.errors import DatasetError, PairLoadError

__all__ = ["ListedPair", "read_pair_list"]

_PATHS = ("source_color", "source_depth", "target_color", "target_depth")
_CAMERA = ("fx", "fy", "cx", "cy", "depth_scale")
_OPTIONAL = ("pair_id", "gt", "init")
_KEYS = (*_PATHS, *_CAMERA, *_OPTIONAL)
_SCALE_RULE = "depth_scale must be a positive, finite number of metres per stored depth unit, got {value!r}"


@dataclass(frozen=True)
class ListedPair:
    """One row, as written; numbers and matrices are checked when the pair loads (naming ``where``)."""

    where: str
    pair_id: str
    values: dict[str, Any]

    def path(self, base: Path, key: str) -> Path:
        value = self.values.get(key)
        if not isinstance(value, str) or not value.strip():
            raise PairLoadError(f"{key}: no file given", field=key)
        path = Path(value.strip()).expanduser()
        return path if path.is_absolute() else base / path

    def number(self, key: str, default: float | None) -> float:
        value = self.values.get(key)
        if value is None or value == "":
            if default is None:
                raise PairLoadError(f"{key}: not given", field=key)
            return default
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise PairLoadError(f"{key}: {value!r} is not a number", field=key) from None
        if not np.isfinite(number):
            raise PairLoadError(f"{key}: must be finite, got {value!r}", field=key)
        return number

    def depth_scale(self, default: float) -> float:
        """The row's ``depth_scale`` (metres per stored depth unit; ``default`` when not given): a
        positive, finite number, else a PairLoadError naming it (0 would make every pixel invalid)."""
        try:
            scale = self.number("depth_scale", default)
        except PairLoadError:  # not a number, or not finite
            scale = -1.0
        if scale <= 0:
            raise PairLoadError(_SCALE_RULE.format(value=self.values.get("depth_scale")), field="depth_scale")
        return scale

    def intrinsics(self) -> np.ndarray:
        """(3,3) K from the row's fx, fy, cx, cy (pixels)."""
        fx, fy, cx, cy = (self.number(k, None) for k in ("fx", "fy", "cx", "cy"))
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def transform(self, base: Path, key: str, tol: float) -> np.ndarray | None:
        """The row's ``gt`` / ``init`` as a rigid 4×4, or None when absent."""
        value = self.values.get(key)
        if value is None or value == "":
            return None
        if isinstance(value, str):
            try:
                matrix: Any = [float(t) for t in value.replace(",", " ").split()]
            except ValueError:
                matrix = read_matrix(self.path(base, key))
        else:
            matrix = value
        try:
            M = np.array(matrix, dtype=np.float64).reshape(4, 4)
        except (TypeError, ValueError):
            raise PairLoadError(f"{key}: expected 16 numbers (a 4×4 matrix)", field=key) from None
        return rigid_transform(M, key, tol=tol)

    def files(self, base: Path) -> list[Path]:
        out = []
        for key in _PATHS:
            try:
                out.append(self.path(base, key))
            except PairLoadError:
                continue
        return out


def read_pair_list(path: Path) -> list[ListedPair]:
    """The rows of a ``.csv`` / ``.toml`` RGB-D pair list.

    Raises:
        DatasetError: unreadable file, unknown or missing columns, no rows, repeated pair ids.
    """
    suffix = path.suffix.lower()
    if suffix == ".csv":
        rows = _read_csv(path)
    elif suffix == ".toml":
        rows = _read_toml(path)
    else:
        raise DatasetError(f"{path}: an RGB-D pair list must be .csv or .toml, not {suffix!r}")
    if not rows:
        raise DatasetError(f"{path}: lists no pairs")
    seen: dict[str, str] = {}
    for row in rows:
        if row.pair_id in seen:
            raise DatasetError(
                f"{path}: pair id {row.pair_id!r} is used by {seen[row.pair_id]} and {row.where}"
            )
        seen[row.pair_id] = row.where
    return rows


def _pair_id(number: int, values: dict[str, Any]) -> str:
    given = values.get("pair_id")
    return str(given) if given not in (None, "") else f"{number:03d}"


def _check_keys(path: Path, keys: list[str], where: str) -> None:
    unknown = [k for k in keys if k not in _KEYS]
    if unknown:
        raise DatasetError(
            f"{path}: {where}unknown column(s) {', '.join(unknown)} (known: {', '.join(_KEYS)})"
        )


def _read_csv(path: Path) -> list[ListedPair]:
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            header = [h.strip().lower() for h in next(reader, [])]
            _check_keys(path, header, "")
            missing = [k for k in _PATHS if k not in header]
            if missing:
                raise DatasetError(f"{path}: the header lacks column(s) {', '.join(missing)}")
            rows = []
            for cells in reader:
                if not any(c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
                    continue
                values = {k: (c.strip() or None) for k, c in zip(header, cells, strict=False)}
                number = len(rows) + 1
                where = f"{path.name} row {number} (line {reader.line_num})"
                rows.append(ListedPair(where, _pair_id(number, values), values))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DatasetError(f"{path}: cannot be read as CSV ({exc})") from exc
    return rows


def _read_toml(path: Path) -> list[ListedPair]:
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise DatasetError(f"{path}: cannot be read as TOML ({exc})") from exc
    top = {k: v for k, v in doc.items() if k != "pairs"}
    bad_top = [k for k in top if k not in (*_CAMERA, "description")]
    if bad_top:
        raise DatasetError(
            f"{path}: unknown top-level key(s) {', '.join(bad_top)} (known: {', '.join(_CAMERA)})"
        )
    if "depth_scale" in top:  # every pair's default: wrong, it is the whole list's error
        scale = top["depth_scale"]
        good = isinstance(scale, int | float) and not isinstance(scale, bool) and np.isfinite(scale)
        if not good or scale <= 0:
            raise DatasetError(f"{path}: " + _SCALE_RULE.format(value=scale))
    tables = doc.get("pairs", [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise DatasetError(f"{path}: 'pairs' must be an array of tables ([[pairs]])")
    rows = []
    for number, table in enumerate(tables, start=1):
        _check_keys(path, list(table), f"pair {number}: ")
        values = {k: v for k, v in top.items() if k in _CAMERA} | dict(table)
        rows.append(ListedPair(f"{path.name} pair {number}", _pair_id(number, values), values))
    return rows
