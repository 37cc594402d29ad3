"""PCD files (``DATA ascii`` and ``DATA binary``; ``binary_compressed`` is refused with a clear error).

The header is read line by line on its own; POINTS must agree with WIDTH × HEIGHT and, for binary data,
the declared points must fit in the file's bytes before anything is allocated.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from regbench.datasets.io.common import (
    MAX_HEADER_BYTES,
    Columns,
    check_fits,
    colors_from_packed,
    fail,
    file_size,
    header_too_long,
    parse_count,
    read_bytes,
    text_table,
)

_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_MAX_HEADER_LINES = 200
#: A format's columns by field name: (values (N,) or (N,k), the declared type).
Table = dict[str, tuple[np.ndarray, np.dtype]]


@dataclass
class PcdHeader:
    fields: list[str]
    codes: list[str]  # numpy type codes ("f4", "u1"…)
    counts: list[int]
    points: int
    data: str
    n_lines: int
    body_start: int


def read_pcd_cloud(path: Path) -> Columns:
    """Points, and normals and packed rgb colours when present."""
    header = pcd_header(path)
    if header.data == "binary_compressed":
        raise fail(path, "PCD 'DATA binary_compressed' is not supported; convert it to binary or ascii")
    data = read_bytes(path)
    table = _pcd_ascii(path, data, header) if header.data == "ascii" else _pcd_binary(path, data, header)
    return _pcd_columns(path, table)


def pcd_header(path: Path) -> PcdHeader:
    """Parse the header lines up to and including ``DATA`` and check its counts against the file size."""
    entries: dict[str, list[str]] = {}
    line_no = 0
    try:
        with open(path, "rb") as fh:
            while "DATA" not in entries:
                raw = fh.readline(MAX_HEADER_BYTES)
                if line_no >= _MAX_HEADER_LINES:
                    raise fail(
                        path,
                        f"PCD header has no 'DATA' line in its first {_MAX_HEADER_LINES} lines, "
                        "this reader's limit (real headers have about 10): not a PCD file it takes",
                    )
                if len(raw) >= MAX_HEADER_BYTES and not raw.endswith(b"\n"):
                    raise fail(path, header_too_long("PCD", f"header line {line_no + 1} runs past the first"))
                if not raw.endswith(b"\n"):
                    raise fail(path, "PCD header has no 'DATA' line (truncated or not a PCD file)")
                line_no += 1
                line = raw.decode("ascii", errors="replace").strip()
                if not line or line.startswith("#"):
                    continue
                key, *values = line.split()
                if key.upper() not in _PCD_KEYS:
                    raise fail(path, f"bad PCD header line {line_no}: {line!r}")
                entries[key.upper()] = values
            body_start = fh.tell()
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror or exc})") from exc
    header = _pcd_header_from(path, entries, line_no, body_start)
    _check_counts(path, header, file_size(path) - body_start)
    return header


def _count(path: Path, entries: dict[str, list[str]], key: str, default: str) -> int:
    values = entries.get(key, [default])
    if len(values) != 1:
        raise fail(path, f"PCD header: {key} holds {len(values)} values, expected one count")
    return parse_count(path, values[0], f"PCD header {key}")


def _pcd_header_from(path: Path, entries: dict[str, list[str]], n_lines: int, body_start: int) -> PcdHeader:
    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in entries:
            raise fail(path, f"PCD header lacks {key}")
    fields = entries["FIELDS"]
    n = len(fields)
    sizes = [parse_count(path, v, "PCD header SIZE") for v in entries["SIZE"]]
    counts = [parse_count(path, v, "PCD header COUNT") for v in entries.get("COUNT", ["1"] * n)]
    width, height = _count(path, entries, "WIDTH", "0"), _count(path, entries, "HEIGHT", "1")
    points = _count(path, entries, "POINTS", str(width * height))
    if "WIDTH" in entries and points != width * height:
        raise fail(path, f"PCD header: POINTS {points} is not WIDTH × HEIGHT = {width} × {height}")
    types = [t.upper() for t in entries["TYPE"]]
    if not (len(sizes) == len(types) == len(counts) == n):
        raise fail(path, f"PCD header: FIELDS has {n} entries but SIZE/TYPE/COUNT have {len(sizes)}/"
                   f"{len(types)}/{len(counts)}")  # fmt: skip
    if n == 0 or 0 in counts:
        raise fail(path, "PCD header: FIELDS is empty or a COUNT is 0")
    codes = []
    for name, t, s in zip(fields, types, sizes, strict=True):
        if t not in ("F", "I", "U") or s not in (1, 2, 4, 8) or (t == "F" and s not in (4, 8)):
            raise fail(path, f"PCD field {name!r} has unsupported TYPE {t} SIZE {s}")
        codes.append({"F": "f", "I": "i", "U": "u"}[t] + str(s))
    mode = (entries["DATA"] or [""])[0].lower()
    if mode not in ("ascii", "binary", "binary_compressed"):
        raise fail(path, f"PCD 'DATA {mode}' is not a known storage mode")
    return PcdHeader(fields, codes, counts, points, mode, n_lines, body_start)


def _check_counts(path: Path, header: PcdHeader, available: int) -> None:
    """Declared points must fit: a binary point takes its record size, an ascii one at least a line."""
    if header.data == "binary":
        record = sum(int(c[1:]) * k for c, k in zip(header.codes, header.counts, strict=True))
        check_fits(path, header.points, record, available, "PCD points")
    elif header.data == "ascii":
        # Each point is a line of sum(COUNT) values: at least one character and a separator per value.
        check_fits(path, header.points, 2 * sum(header.counts), available + 1, "PCD points")


def _pcd_ascii(path: Path, data: bytes, header: PcdHeader) -> Table:
    lines = [line.strip() for line in data[header.body_start :].decode("latin-1").splitlines()]
    first = header.n_lines + 1
    while lines and not lines[-1]:
        lines.pop()
    if len(lines) < header.points:
        raise fail(path, f"truncated: the header declares {header.points} points, the file has {len(lines)}")
    values = text_table(path, lines[: header.points], range(first, first + header.points), sum(header.counts))
    table, col = {}, 0
    for name, code, count in zip(header.fields, header.codes, header.counts, strict=True):
        column = values[:, col] if count == 1 else values[:, col : col + count]
        col += count
        if name.lower() in ("rgb", "rgba") and count == 1:
            # ASCII files print the packed float's value; round-trip it through float32 to get the bits back.
            with np.errstate(invalid="ignore", over="ignore"):
                column = (
                    column.astype(np.float32).view(np.uint32) if code == "f4" else column.astype(np.uint32)
                )
        table[name] = (column, np.dtype(code))
    return table


def _pcd_binary(path: Path, data: bytes, header: PcdHeader) -> Table:
    # Positional field names: PCL pads with repeated "_" fields, and names need not be valid numpy names.
    dtype = np.dtype(
        [
            (f"_{k}", "<" + code) if count == 1 else (f"_{k}", "<" + code, (count,))
            for k, (code, count) in enumerate(zip(header.codes, header.counts, strict=True))
        ]
    )
    need = header.points * dtype.itemsize
    have = len(data) - header.body_start
    if have < need:
        raise fail(path, f"truncated: {header.points} points need {need} bytes, the file holds {have}")
    arr = np.frombuffer(data, dtype=dtype, count=header.points, offset=header.body_start)
    table = {}
    for k, (name, code) in enumerate(zip(header.fields, header.codes, strict=True)):
        column = np.ascontiguousarray(arr[f"_{k}"])
        if name.lower() in ("rgb", "rgba") and column.dtype.itemsize == 4 and column.ndim == 1:
            column = column.view(np.uint32)  # the float's bits are 0x00RRGGBB
        table.setdefault(name, (column, np.dtype(code)))
    return table


def _pcd_columns(path: Path, table: Table) -> Columns:
    if not all(k in table and table[k][0].ndim == 1 for k in "xyz"):
        raise fail(path, "PCD FIELDS lack x, y or z")
    points = np.stack([table[k][0].astype(np.float64) for k in "xyz"], axis=1)
    normals = None
    for names in (("normal_x", "normal_y", "normal_z"), ("nx", "ny", "nz")):
        if all(k in table and table[k][0].ndim == 1 for k in names):
            normals = np.stack([table[k][0].astype(np.float64) for k in names], axis=1)
            break
    colors = None
    packed = table.get("rgb") or table.get("rgba")
    if packed is not None and packed[0].ndim == 1:
        colors = colors_from_packed(packed[0])
    return Columns(points, normals, colors)
