"""Our own point-cloud and matrix readers, with errors that name the file (and line) that is wrong.

Formats: PLY (ascii, binary_little_endian, binary_big_endian), PCD (ascii, binary), whitespace text
(``.xyz``/``.txt``/``.pts``) and NumPy ``.npy``. Every failure raises
:class:`~regbench.errors.PairLoadError` with ``path`` set, so the runner can record the pair as skipped and
say which file was at fault. Clouds with NaN/inf points or no points at all are rejected, never cleaned
silently: a benchmark must not quietly change its inputs.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from regbench.errors import InvalidInputError, PairLoadError
from regbench.geometry import nearest_rotation, rigid_defect
from regbench.types import PointCloud

__all__ = [
    "CLOUD_SUFFIXES",
    "read_cloud",
    "read_info",
    "read_log",
    "read_matrix",
    "rigid_transform",
]

#: Tolerance on max|RᵀR − I| under which a rotation block is re-orthonormalised instead of rejected. Real
#: ground truth is not orthonormal to the core's 1e-6: every 3DMatch redkitchen gt.log block misses it
#: (median 1.2e-4, worst 5.1e-4); Open3D's init.log misses it by 1e-5. Scale or shear errors are far larger.
GT_ROUNDING_TOL = 2e-3


@dataclass
class _Columns:
    """What a format reader extracts: (N,3) points in file units, optional (N,3) normals, colours in [0,1]."""

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None


def _fail(path: Path, message: str) -> PairLoadError:
    return PairLoadError(f"{path}: {message}", path=str(path))


# --------------------------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------------------------


def read_cloud(path: Path | str, *, unit_scale: float = 1.0) -> PointCloud:
    """Read a point cloud, dispatching on the suffix.

    Args:
        path: a ``.ply``, ``.pcd``, ``.xyz``, ``.txt``, ``.pts`` or ``.npy`` file.
        unit_scale: metres per file unit; points are multiplied by it (normals and colours are not).

    Returns:
        A :class:`PointCloud`: (N,3) float64 points in metres, plus normals/colours when the file has them.

    Raises:
        PairLoadError: naming the file, for a missing file, unknown suffix, bad header, truncated or
            corrupt data, wrong column count, NaN/inf points or an empty cloud.
    """
    path = Path(path)
    if not (np.isfinite(unit_scale) and unit_scale > 0):
        raise InvalidInputError(f"unit_scale: must be a finite positive number, got {unit_scale}")
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        known = ", ".join(sorted(_READERS))
        raise _fail(path, f"unknown point-cloud format {path.suffix!r} (known: {known})")
    if not path.is_file():
        raise _fail(path, "no such file")
    return _to_cloud(path, reader(path), unit_scale)


def read_matrix(path: Path | str) -> np.ndarray:
    """Read a 4×4 matrix: a text file of 16 numbers (any layout; whitespace or commas; ``#`` comments)
    or a ``.npy`` array of shape (4,4) or (16,).

    Returns:
        (4,4) float64, not checked for rigidity (see :func:`rigid_transform`).
    """
    path = Path(path)
    if path.suffix.lower() == ".npy":
        return _read_npy_matrix(path)
    values: list[float] = []
    for line_no, tokens in _numeric_lines(path):
        values.extend(_floats(path, line_no, tokens))
    if len(values) != 16:
        raise _fail(path, f"holds {len(values)} numbers, expected 16 (a 4×4 matrix)")
    return np.array(values, dtype=np.float64).reshape(4, 4)


def _read_npy_matrix(path: Path) -> np.ndarray:
    if not path.is_file():
        raise _fail(path, "no such file")
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise _fail(path, f"not a readable .npy array ({exc})") from exc
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu" or arr.size != 16:
        raise _fail(path, f"holds {getattr(arr, 'shape', '?')} values, expected a 4×4 numeric matrix")
    return arr.astype(np.float64).reshape(4, 4)


def read_log(path: Path | str) -> list[tuple[int, int, int, np.ndarray]]:
    """Read a Redwood/3DMatch ``.log`` file: blocks of a line ``i j n`` followed by 4 rows of a 4×4 matrix.

    Returns:
        ``[(i, j, n, T), ...]`` in file order, T (4,4) float64 (3DMatch: T maps fragment j into fragment i).
    """
    return _read_blocks(Path(path), 4)


def read_info(path: Path | str) -> list[tuple[int, int, int, np.ndarray]]:
    """Read a 3DMatch ``gt.info`` file: blocks of ``i j n`` followed by 6 rows of a 6×6 information matrix.

    Returns:
        ``[(i, j, n, M), ...]`` in file order, M (6,6) float64.
    """
    return _read_blocks(Path(path), 6)


def rigid_transform(
    value: object, where: str, *, tol: float = GT_ROUNDING_TOL, path: str | None = None
) -> np.ndarray:
    """Validate a 4×4 (or flat 16) matrix as a rigid transform; re-orthonormalise rounding-level defects.

    Real GT files store rotations rounded or from float32 pipelines, so RᵀR misses I by ~10⁻⁵…10⁻³
    (3DMatch gt.log: up to 5e-4). A defect up to ``tol``
    (with det R > 0 and bottom row [0 0 0 1]) is projected onto SO(3) by SVD; anything worse — scaling,
    shear, a reflection — raises.

    Raises:
        PairLoadError: ``"{where}: <defect>"`` (e.g. ``"gt: has a reflection (det R = −1)"``).
    """
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PairLoadError(f"{where}: not a numeric 4×4 matrix ({exc})", field=where, path=path) from exc
    if T.shape == (16,):
        T = T.reshape(4, 4)
    defect = rigid_defect(T)
    if defect is None:
        return T
    R = T[:3, :3] if T.shape == (4, 4) else None
    near_rigid = (
        R is not None
        and np.all(np.isfinite(T))
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
        and np.linalg.det(R) > 0
        and float(np.abs(R.T @ R - np.eye(3)).max()) <= tol
    )
    if not near_rigid:
        raise PairLoadError(f"{where}: {defect}", field=where, path=path)
    T = T.copy()
    T[:3, :3] = nearest_rotation(R)
    return T


# --------------------------------------------------------------------------------------------------------
# Shared helpers
# --------------------------------------------------------------------------------------------------------


def _to_cloud(path: Path, cols: _Columns, unit_scale: float) -> PointCloud:
    """Check the columns (non-empty, finite) and build the cloud in metres."""
    points = np.asarray(cols.points, dtype=np.float64)
    if len(points) == 0:
        raise _fail(path, "the cloud is empty")
    bad = int(np.count_nonzero(~np.isfinite(points).all(axis=1)))
    if bad:
        raise _fail(path, f"{bad} of {len(points)} points have NaN or infinite coordinates")
    if cols.normals is not None:
        bad = int(np.count_nonzero(~np.isfinite(cols.normals).all(axis=1)))
        if bad:
            raise _fail(path, f"{bad} of {len(points)} normals have NaN or infinite values")
    try:
        return PointCloud(points * unit_scale, cols.normals, cols.colors)
    except InvalidInputError as exc:
        raise _fail(path, exc.message) from exc


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})") from exc


_SPLIT = re.compile(r"[,\s]+")


def _numeric_lines(path: Path) -> list[tuple[int, list[str]]]:
    """Non-empty, non-comment lines as (1-based line number, tokens split on whitespace or commas)."""
    text = _read_bytes(path).decode("utf-8", errors="replace")
    out = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        stripped = line.split("#", 1)[0].strip()
        if stripped:
            out.append((line_no, _SPLIT.split(stripped.strip(","))))
    return out


def _floats(path: Path, line_no: int, tokens: list[str]) -> list[float]:
    try:
        return [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise _fail(path, f"line {line_no}: {bad!r} is not a number") from None


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_blocks(path: Path, rows: int) -> list[tuple[int, int, int, np.ndarray]]:
    """Blocks of a header line ``i j n`` followed by ``rows`` lines of ``rows`` numbers."""
    lines = _numeric_lines(path)
    blocks = []
    k = 0
    while k < len(lines):
        line_no, tokens = lines[k]
        header = _floats(path, line_no, tokens)
        if len(header) != 3 or any(v != int(v) for v in header):
            raise _fail(path, f"line {line_no}: expected a block header 'i j n' (3 integers), found {tokens}")
        if k + rows >= len(lines):
            raise _fail(path, f"line {line_no}: the block ends early (expected {rows} matrix rows after it)")
        matrix = []
        for row_no, row_tokens in lines[k + 1 : k + 1 + rows]:
            values = _floats(path, row_no, row_tokens)
            if len(values) != rows:
                raise _fail(path, f"line {row_no}: expected {rows} numbers, found {len(values)}")
            matrix.append(values)
        i, j, n = (int(v) for v in header)
        blocks.append((i, j, n, np.array(matrix, dtype=np.float64)))
        k += 1 + rows
    return blocks


def _text_table(path: Path, lines: list[str], line_numbers: Sequence[int], columns: int) -> np.ndarray:
    """Parse text rows of exactly ``columns`` numbers into (len(lines), columns) float64.

    ``line_numbers[k]`` is the file line number of ``lines[k]`` (for messages).
    """
    tokens = " ".join(lines).split()
    if len(tokens) != len(lines) * columns:
        for line_no, line in zip(line_numbers, lines, strict=True):
            found = len(line.split())
            if found != columns:
                raise _fail(path, f"line {line_no}: has {found} values, expected {columns}")
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        for line_no, line in zip(line_numbers, lines, strict=True):
            _floats(path, line_no, line.split())
        raise
    return values.reshape(len(lines), columns)


def _colors_from_channels(r: np.ndarray, g: np.ndarray, b: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """(N,3) colours in [0,1]: integer channels are divided by their type's maximum (uchar → /255)."""
    rgb = np.stack([r, g, b], axis=1).astype(np.float64)
    if dtype.kind in "iu":
        rgb /= float(np.iinfo(dtype).max)
    return rgb


def _colors_from_packed(packed: np.ndarray) -> np.ndarray:
    """(N,3) colours in [0,1] from uint32 values 0x00RRGGBB (PCL's packed rgb)."""
    packed = packed.astype(np.uint32)
    rgb = np.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF], axis=1)
    return rgb.astype(np.float64) / 255.0


# --------------------------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------------------------

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
#: A format's columns by property name: (values as float64 (N,) or (N,k), the declared type).
_Table = dict[str, tuple[np.ndarray, np.dtype]]

_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _PlyProperty:
    name: str
    code: str  # numpy type code of the value ("f4"…)
    count_code: str | None = None  # list properties: type code of the length prefix


@dataclass
class _PlyElement:
    name: str
    count: int
    properties: list[_PlyProperty] = field(default_factory=list)

    @property
    def has_lists(self) -> bool:
        return any(p.count_code is not None for p in self.properties)


@dataclass
class _PlyHeader:
    fmt: str
    elements: list[_PlyElement]
    n_lines: int  # header lines including end_header
    body_start: int  # byte offset of the data


def _read_ply(path: Path) -> _Columns:
    data = _read_bytes(path)
    header = _ply_header(path, data)
    names = [e.name for e in header.elements]
    if "vertex" not in names:
        raise _fail(path, "PLY header has no 'vertex' element")
    if header.fmt == "ascii":
        table = _ply_ascii_vertices(path, data, header)
    else:
        table = _ply_binary_vertices(path, data, header)
    return _ply_columns(path, table)


def _ply_header(path: Path, data: bytes) -> _PlyHeader:
    """Parse the header up to ``end_header``; errors name the offending header line."""
    if not data.startswith(b"ply"):
        raise _fail(path, "not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise _fail(path, "PLY header has no 'end_header' line (truncated or not a PLY file)")
    body_start = end + len(b"end_header")
    body_start += 2 if data[body_start : body_start + 2] == b"\r\n" else 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    fmt: str | None = None
    elements: list[_PlyElement] = []
    for line_no, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _PLY_FORMATS:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append(_PlyElement(words[1], int(words[2])))
        elif words[0] == "property" and elements:
            elements[-1].properties.append(_ply_property(path, line_no, words))
        else:
            raise _fail(path, f"bad PLY header line {line_no}: {line.strip()!r}")
    if fmt is None:
        raise _fail(path, "PLY header has no valid 'format' line")
    return _PlyHeader(fmt, elements, len(lines) + 1, body_start)


def _ply_property(path: Path, line_no: int, words: list[str]) -> _PlyProperty:
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return _PlyProperty(words[2], _PLY_TYPES[words[1]])
    if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
        return _PlyProperty(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]])
    raise _fail(path, f"bad PLY property at header line {line_no}: {' '.join(words)!r}")


def _vertex_element(path: Path, header: _PlyHeader) -> tuple[_PlyElement, list[_PlyElement]]:
    """The vertex element and the elements stored before it."""
    k = [e.name for e in header.elements].index("vertex")
    vertex = header.elements[k]
    if vertex.has_lists:
        raise _fail(path, "PLY 'vertex' element has list properties, which are not supported")
    if len({p.name for p in vertex.properties}) != len(vertex.properties):
        raise _fail(path, "PLY 'vertex' element repeats a property name")
    return vertex, header.elements[:k]


def _ply_ascii_vertices(path: Path, data: bytes, header: _PlyHeader) -> _Table:
    """Vertex columns of an ASCII PLY: one element instance per line, as every writer we know does it."""
    vertex, before = _vertex_element(path, header)
    skip = sum(e.count for e in before)
    body = data[header.body_start :].decode("latin-1")
    # Split only as far as needed: the Stanford scans carry 204800 range_grid lines after the vertices.
    lines = body.split("\n", skip + vertex.count)[skip : skip + vertex.count]
    lines = [line.strip() for line in lines]
    if len(lines) < vertex.count or (lines and not lines[-1]):
        found = len([line for line in lines if line])
        raise _fail(path, f"truncated: the header declares {vertex.count} vertices, the file holds {found}")
    first_line_no = header.n_lines + skip + 1
    line_numbers = range(first_line_no, first_line_no + len(lines))
    values = _text_table(path, lines, line_numbers, len(vertex.properties))
    return {p.name: (values[:, k], np.dtype(p.code)) for k, p in enumerate(vertex.properties)}


def _ply_binary_vertices(path: Path, data: bytes, header: _PlyHeader) -> _Table:
    """Vertex columns of a binary PLY, skipping (and walking, for list properties) the elements before it."""
    endian = _PLY_FORMATS[header.fmt]
    vertex, before = _vertex_element(path, header)
    offset = header.body_start
    for element in before:
        offset = _skip_binary_element(path, data, offset, element, endian)
    dtype = np.dtype([(p.name, endian + p.code) for p in vertex.properties])
    need = vertex.count * dtype.itemsize
    if offset + need > len(data):
        have = max(len(data) - offset, 0)
        raise _fail(path, f"truncated: {vertex.count} vertices need {need} bytes, the file holds {have}")
    arr = np.frombuffer(data, dtype=dtype, count=vertex.count, offset=offset)
    return {p.name: (arr[p.name].astype(np.float64), np.dtype(p.code)) for p in vertex.properties}


def _skip_binary_element(path: Path, data: bytes, offset: int, element: _PlyElement, endian: str) -> int:
    """Byte offset after ``element``'s data; list properties are walked instance by instance."""
    if not element.has_lists:
        return offset + element.count * sum(np.dtype(p.code).itemsize for p in element.properties)
    plan = [
        (np.dtype(p.code).itemsize, None if p.count_code is None else endian + _struct_code(p.count_code))
        for p in element.properties
    ]
    for _ in range(element.count):
        for size, count_fmt in plan:
            if count_fmt is None:
                offset += size
                continue
            try:
                (n,) = struct.unpack_from(count_fmt, data, offset)
            except struct.error:
                raise _fail(path, f"truncated inside the PLY '{element.name}' element") from None
            offset += struct.calcsize(count_fmt) + n * size
    if offset > len(data):
        raise _fail(path, f"truncated inside the PLY '{element.name}' element")
    return offset


def _struct_code(code: str) -> str:
    return {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}[code]


def _ply_columns(path: Path, table: _Table) -> _Columns:
    if not all(k in table for k in "xyz"):
        raise _fail(path, "PLY 'vertex' element lacks x, y or z")
    points = np.stack([table[k][0] for k in "xyz"], axis=1)
    normals = None
    if all(k in table for k in ("nx", "ny", "nz")):
        normals = np.stack([table[k][0] for k in ("nx", "ny", "nz")], axis=1)
    colors = None
    if all(k in table for k in ("red", "green", "blue")):
        colors = _colors_from_channels(table["red"][0], table["green"][0], table["blue"][0], table["red"][1])
    return _Columns(points, normals, colors)


# --------------------------------------------------------------------------------------------------------
# PCD
# --------------------------------------------------------------------------------------------------------

_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


@dataclass
class _PcdHeader:
    fields: list[str]
    codes: list[str]  # numpy type codes ("f4", "u1"…)
    counts: list[int]
    points: int
    data: str
    n_lines: int
    body_start: int


def _read_pcd(path: Path) -> _Columns:
    data = _read_bytes(path)
    header = _pcd_header(path, data)
    if header.data == "binary_compressed":
        raise _fail(path, "PCD 'DATA binary_compressed' is not supported; convert it to binary or ascii")
    table = _pcd_ascii(path, data, header) if header.data == "ascii" else _pcd_binary(path, data, header)
    return _pcd_columns(path, table)


def _pcd_header(path: Path, data: bytes) -> _PcdHeader:
    """Parse the header lines up to and including ``DATA``."""
    entries: dict[str, list[str]] = {}
    offset, line_no = 0, 0
    while "DATA" not in entries:
        end = data.find(b"\n", offset)
        if end < 0 or line_no > 200:
            raise _fail(path, "PCD header has no 'DATA' line (truncated or not a PCD file)")
        line_no += 1
        line = data[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *values = line.split()
        if key.upper() not in _PCD_KEYS:
            raise _fail(path, f"bad PCD header line {line_no}: {line!r}")
        entries[key.upper()] = values
    return _pcd_header_from(path, entries, line_no, offset)


def _pcd_header_from(path: Path, entries: dict[str, list[str]], n_lines: int, body_start: int) -> _PcdHeader:
    for key in ("FIELDS", "SIZE", "TYPE"):
        if key not in entries:
            raise _fail(path, f"PCD header lacks {key}")
    fields = entries["FIELDS"]
    n = len(fields)
    try:
        sizes = [int(v) for v in entries["SIZE"]]
        counts = [int(v) for v in entries.get("COUNT", ["1"] * n)]
        width, height = int(entries.get("WIDTH", ["0"])[0]), int(entries.get("HEIGHT", ["1"])[0])
        points = int(entries["POINTS"][0]) if "POINTS" in entries else width * height
    except (ValueError, IndexError):
        raise _fail(path, "PCD header has a non-integer SIZE, COUNT, WIDTH, HEIGHT or POINTS") from None
    types = [t.upper() for t in entries["TYPE"]]
    if not (len(sizes) == len(types) == len(counts) == n):
        raise _fail(path, f"PCD header: FIELDS has {n} entries but SIZE/TYPE/COUNT have {len(sizes)}/"
                    f"{len(types)}/{len(counts)}")  # fmt: skip
    codes = []
    for name, t, s in zip(fields, types, sizes, strict=True):
        if t not in "FIU" or s not in (1, 2, 4, 8) or (t == "F" and s not in (4, 8)):
            raise _fail(path, f"PCD field {name!r} has unsupported TYPE {t} SIZE {s}")
        codes.append({"F": "f", "I": "i", "U": "u"}[t] + str(s))
    mode = (entries["DATA"] or [""])[0].lower()
    if mode not in ("ascii", "binary", "binary_compressed"):
        raise _fail(path, f"PCD 'DATA {mode}' is not a known storage mode")
    return _PcdHeader(fields, codes, counts, points, mode, n_lines, body_start)


def _pcd_ascii(path: Path, data: bytes, header: _PcdHeader) -> _Table:
    lines = [line.strip() for line in data[header.body_start :].decode("latin-1").splitlines()]
    first = header.n_lines + 1
    while lines and not lines[-1]:
        lines.pop()
    if len(lines) < header.points:
        raise _fail(path, f"truncated: the header declares {header.points} points, the file has {len(lines)}")
    values = _text_table(
        path, lines[: header.points], range(first, first + header.points), sum(header.counts)
    )
    table, col = {}, 0
    for name, code, count in zip(header.fields, header.codes, header.counts, strict=True):
        column = values[:, col] if count == 1 else values[:, col : col + count]
        col += count
        if name.lower() in ("rgb", "rgba") and count == 1:
            # ASCII files print the packed float's value; round-trip it through float32 to get the bits back.
            column = column.astype(np.float32).view(np.uint32) if code == "f4" else column.astype(np.uint32)
        table[name] = (column, np.dtype(code))
    return table


def _pcd_binary(path: Path, data: bytes, header: _PcdHeader) -> _Table:
    names = _unique_names(header.fields)  # PCL pads with repeated "_" fields
    dtype = np.dtype(
        [
            (name, "<" + code) if count == 1 else (name, "<" + code, (count,))
            for name, code, count in zip(names, header.codes, header.counts, strict=True)
        ]
    )
    need = header.points * dtype.itemsize
    have = len(data) - header.body_start
    if have < need:
        raise _fail(path, f"truncated: {header.points} points need {need} bytes, the file holds {have}")
    arr = np.frombuffer(data, dtype=dtype, count=header.points, offset=header.body_start)
    table = {}
    for name, unique, code in zip(header.fields, names, header.codes, strict=True):
        column = np.ascontiguousarray(arr[unique])
        if name.lower() in ("rgb", "rgba") and column.dtype.itemsize == 4 and column.ndim == 1:
            column = column.view(np.uint32)  # the float's bits are 0x00RRGGBB
        table[name] = (column, np.dtype(code))
    return table


def _unique_names(fields: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for name in fields:
        k = seen.get(name, 0)
        seen[name] = k + 1
        out.append(name if k == 0 else f"{name}__{k}")
    return out


def _pcd_columns(path: Path, table: _Table) -> _Columns:
    if not all(k in table and table[k][0].ndim == 1 for k in "xyz"):
        raise _fail(path, "PCD FIELDS lack x, y or z")
    points = np.stack([table[k][0].astype(np.float64) for k in "xyz"], axis=1)
    normals = None
    for names in (("normal_x", "normal_y", "normal_z"), ("nx", "ny", "nz")):
        if all(k in table for k in names):
            normals = np.stack([table[k][0].astype(np.float64) for k in names], axis=1)
            break
    colors = None
    packed = table.get("rgb") or table.get("rgba")
    if packed is not None and packed[0].ndim == 1:
        colors = _colors_from_packed(packed[0])
    return _Columns(points, normals, colors)


# --------------------------------------------------------------------------------------------------------
# Text columns and NumPy
# --------------------------------------------------------------------------------------------------------


def _read_text(path: Path) -> _Columns:
    """Whitespace (or comma) columns ``x y z`` or ``x y z nx ny nz``; ``#``/``//`` comments skipped.

    A ``.pts`` file may start with a line holding only the point count, which is skipped.
    """
    text = _read_bytes(path).decode("utf-8", errors="replace")
    numbered = [
        (k, line.strip().replace(",", " "))
        for k, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith(("#", "//"))
    ]
    if path.suffix.lower() == ".pts" and numbered and numbered[0][1].isdigit():
        numbered = numbered[1:]
    if not numbered:
        raise _fail(path, "the cloud is empty")
    line_numbers = [k for k, _ in numbered]
    lines = [line for _, line in numbered]
    columns = len(lines[0].split())
    if columns not in (3, 6):
        expected = "expected 3 (x y z) or 6 (x y z nx ny nz)"
        raise _fail(path, f"line {line_numbers[0]}: has {columns} columns, {expected}")
    values = _text_table(path, lines, line_numbers, columns)
    return _Columns(values[:, :3], values[:, 3:6] if columns == 6 else None)


def _read_npy(path: Path) -> _Columns:
    """(N,3) xyz or (N,6) xyz + normals, any real numeric dtype."""
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise _fail(path, f"not a readable .npy array ({exc})") from exc
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "fiu":
        kind = getattr(arr, "dtype", type(arr).__name__)
        raise _fail(path, f"holds {kind} values, expected a numeric array")
    if arr.ndim == 1 and arr.size == 0:
        raise _fail(path, "the cloud is empty")
    if arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise _fail(path, f"has shape {arr.shape}, expected (N, 3) or (N, 6) = xyz + normals")
    arr = arr.astype(np.float64)
    return _Columns(arr[:, :3], arr[:, 3:] if arr.shape[1] == 6 else None)


_READERS: dict[str, Callable[[Path], _Columns]] = {
    ".ply": _read_ply,
    ".pcd": _read_pcd,
    ".xyz": _read_text,
    ".txt": _read_text,
    ".pts": _read_text,
    ".npy": _read_npy,
}

#: Suffixes :func:`read_cloud` understands (lower case, with the dot).
CLOUD_SUFFIXES: tuple[str, ...] = tuple(_READERS)
