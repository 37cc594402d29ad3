"""PLY files (ascii, binary_little_endian, binary_big_endian): the header, the vertex columns, the faces.

The header is read on its own first, and every element count it declares is checked against the bytes
the file holds (a binary instance needs at least its fixed-size properties and list length prefixes, an
ascii instance at least one line), so a header declaring 10²⁰ vertices is rejected before anything is
allocated or read.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from regbench.datasets.io.common import (
    Columns,
    check_fits,
    colors_from_channels,
    fail,
    file_size,
    parse_count,
    read_bytes,
    read_header,
    text_table,
)
from regbench.gaussians import F_DC, F_REST, GS_CLASS, OPACITY, ROTATION, SCALE, dc_color, sigmoid

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
#: A format's columns by property name: (values as float64 (N,) or (N,k), the declared type).
Table = dict[str, tuple[np.ndarray, np.dtype]]
#: (where, vertex indices) of one polygon, ``where`` naming its line or face number for messages.
Polygon = tuple[str, list[int]]

_PLY_FORMATS = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}
_STRUCT_CODES = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


@dataclass
class PlyProperty:
    name: str
    code: str  # numpy type code of the value ("f4"…)
    count_code: str | None = None  # list properties: (integer) type code of the length prefix

    @property
    def min_bytes(self) -> int:
        """Bytes one binary instance of this property takes at least (a list may be empty)."""
        if self.count_code is None:
            return np.dtype(self.code).itemsize
        return np.dtype(self.count_code).itemsize


@dataclass
class PlyElement:
    name: str
    count: int
    properties: list[PlyProperty] = field(default_factory=list)

    @property
    def has_lists(self) -> bool:
        return any(p.count_code is not None for p in self.properties)


@dataclass
class PlyHeader:
    fmt: str
    elements: list[PlyElement]
    n_lines: int  # header lines including end_header
    body_start: int  # byte offset of the data

    @property
    def endian(self) -> str:
        return _PLY_FORMATS[self.fmt]


def read_ply_cloud(path: Path) -> Columns:
    """The vertex columns of a PLY file: x, y, z and, when present, normals and colours."""
    header, data = read_ply(path)
    return ply_columns(path, vertex_table(path, data, header))


def read_ply(path: Path) -> tuple[PlyHeader, bytes]:
    """The checked header and the file's bytes (read only once the header's counts fit the file)."""
    header = ply_header(path)
    if "vertex" not in [e.name for e in header.elements]:
        raise fail(path, "PLY header has no 'vertex' element")
    return header, read_bytes(path)


def ply_header(path: Path) -> PlyHeader:
    """Parse the header up to ``end_header`` and check its counts against the file size.

    Raises:
        PairLoadError: naming the offending header line, or a count the file cannot hold.
    """
    head = read_header(path, b"end_header", "PLY")
    if not head.startswith(b"ply"):
        raise fail(path, "not a PLY file (it does not start with 'ply')")
    end = head.find(b"end_header")
    body_start = len(head)
    lines = head[:end].decode("ascii", errors="replace").splitlines()
    fmt: str | None = None
    elements: list[PlyElement] = []
    for line_no, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _PLY_FORMATS:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3:
            count = parse_count(path, words[2], f"PLY header line {line_no}")
            elements.append(PlyElement(words[1], count))
        elif words[0] == "property" and elements:
            elements[-1].properties.append(_ply_property(path, line_no, words))
        else:
            raise fail(path, f"bad PLY header line {line_no}: {line.strip()!r}")
    if fmt is None:
        raise fail(path, "PLY header has no valid 'format' line")
    header = PlyHeader(fmt, elements, len(lines) + 1, body_start)
    _check_counts(path, header, file_size(path) - body_start)
    return header


def _ply_property(path: Path, line_no: int, words: list[str]) -> PlyProperty:
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return PlyProperty(words[2], _PLY_TYPES[words[1]])
    if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and words[3] in _PLY_TYPES:
        if _PLY_TYPES[words[2]][0] == "f":
            raise fail(path, f"PLY header line {line_no}: a list's length type must be an integer type")
        return PlyProperty(words[4], _PLY_TYPES[words[3]], _PLY_TYPES[words[2]])
    raise fail(path, f"bad PLY property at header line {line_no}: {' '.join(words)!r}")


def _check_counts(path: Path, header: PlyHeader, available: int) -> None:
    """Every element's instances must fit in the data bytes together (before anything is allocated)."""
    for element in header.elements:
        if header.fmt == "ascii":
            # One line per instance: at least its newline (the last may lack one).
            check_fits(path, element.count, 1, available + 1, f"PLY '{element.name}' instances")
            available -= element.count
        else:
            size = sum(p.min_bytes for p in element.properties)
            check_fits(path, element.count, size, available, f"PLY '{element.name}' instances")
            available -= element.count * size


def _vertex_element(path: Path, header: PlyHeader) -> tuple[PlyElement, list[PlyElement]]:
    """The vertex element and the elements stored before it."""
    k = [e.name for e in header.elements].index("vertex")
    vertex = header.elements[k]
    if vertex.has_lists:
        raise fail(path, "PLY 'vertex' element has list properties, which are not supported")
    names = [p.name for p in vertex.properties]
    if len(set(names)) != len(names):
        raise fail(path, "PLY 'vertex' element repeats a property name")
    if not all(k in names for k in "xyz"):
        raise fail(path, "PLY 'vertex' element lacks x, y or z")
    return vertex, header.elements[:k]


def vertex_table(path: Path, data: bytes, header: PlyHeader) -> Table:
    """The vertex element's columns, ascii or binary."""
    if header.fmt == "ascii":
        return _ascii_vertices(path, data, header)
    return _binary_vertices(path, data, header)


def _ascii_vertices(path: Path, data: bytes, header: PlyHeader) -> Table:
    """Vertex columns of an ASCII PLY: one element instance per line, as every writer we know does it."""
    vertex, before = _vertex_element(path, header)
    skip = sum(e.count for e in before)
    body = data[header.body_start :].decode("latin-1")
    # Split only as far as needed: the Stanford scans carry 204800 range_grid lines after the vertices.
    lines = body.split("\n", skip + vertex.count)[skip : skip + vertex.count]
    lines = [line.strip() for line in lines]
    if len(lines) < vertex.count or (lines and not lines[-1]):
        found = len([line for line in lines if line])
        raise fail(path, f"truncated: the header declares {vertex.count} vertices, the file holds {found}")
    first_line_no = header.n_lines + skip + 1
    line_numbers = range(first_line_no, first_line_no + len(lines))
    values = text_table(path, lines, line_numbers, len(vertex.properties))
    return {p.name: (values[:, k], np.dtype(p.code)) for k, p in enumerate(vertex.properties)}


def _binary_vertices(path: Path, data: bytes, header: PlyHeader) -> Table:
    """Vertex columns of a binary PLY, skipping (and walking, for list properties) the elements before it."""
    vertex, before = _vertex_element(path, header)
    offset = header.body_start
    for element in before:
        offset = skip_binary_element(path, data, offset, element, header.endian)
    # Positional field names: property names need not be valid (or distinct from numpy's) field names.
    dtype = np.dtype([(f"_{k}", header.endian + p.code) for k, p in enumerate(vertex.properties)])
    need = vertex.count * dtype.itemsize
    if offset + need > len(data):
        have = max(len(data) - offset, 0)
        raise fail(path, f"truncated: {vertex.count} vertices need {need} bytes, the file holds {have}")
    arr = np.frombuffer(data, dtype=dtype, count=vertex.count, offset=offset)
    return {
        p.name: (arr[f"_{k}"].astype(np.float64), np.dtype(p.code)) for k, p in enumerate(vertex.properties)
    }


def _list_length(path: Path, data: bytes, offset: int, count_fmt: str, where: str) -> int:
    try:
        (n,) = struct.unpack_from(count_fmt, data, offset)
    except struct.error:
        raise fail(path, f"truncated inside {where}") from None
    if n < 0:
        raise fail(path, f"{where}: a list has the negative length {n}")
    return int(n)


def skip_binary_element(path: Path, data: bytes, offset: int, element: PlyElement, endian: str) -> int:
    """Byte offset after ``element``'s data; list properties are walked instance by instance."""
    if not element.has_lists:
        return offset + element.count * sum(np.dtype(p.code).itemsize for p in element.properties)
    plan = [
        (np.dtype(p.code).itemsize, None if p.count_code is None else endian + _STRUCT_CODES[p.count_code])
        for p in element.properties
    ]
    where = f"the PLY '{element.name}' element"
    for _ in range(element.count):
        for size, count_fmt in plan:
            if count_fmt is None:
                offset += size
                continue
            n = _list_length(path, data, offset, count_fmt, where)
            offset += struct.calcsize(count_fmt) + n * size
        if offset > len(data):
            raise fail(path, f"truncated inside {where}")
    return offset


def ply_columns(path: Path, table: Table) -> Columns:
    """Points, and normals (nx, ny, nz) and colours (red, green, blue) when all three are present."""
    if not all(k in table for k in "xyz"):
        raise fail(path, "PLY 'vertex' element lacks x, y or z")
    points = np.stack([table[k][0] for k in "xyz"], axis=1)
    normals = None
    if all(k in table for k in ("nx", "ny", "nz")):
        normals = np.stack([table[k][0] for k in ("nx", "ny", "nz")], axis=1)
    colors = None
    if all(k in table for k in ("red", "green", "blue")):
        colors = colors_from_channels(table["red"][0], table["green"][0], table["blue"][0], table["red"][1])
    attributes = gaussian_attributes(path, table)
    if colors is None and F_DC in attributes:
        colors = dc_color(attributes[F_DC])
    if normals is not None and not np.any(normals):  # 3DGS exports write nx = ny = nz = 0
        normals = None
    return Columns(points, normals, colors, attributes, length_attributes=(SCALE,))


def _numbered(table: Table, prefix: str) -> list[str]:
    """``prefix0``, ``prefix1``, … as far as the table has them (in order)."""
    names = []
    while f"{prefix}{len(names)}" in table:
        names.append(f"{prefix}{len(names)}")
    return names


def gaussian_attributes(path: Path, table: Table) -> dict[str, np.ndarray]:
    """The 3DGS properties of a vertex table, converted (regbench.gaussians): ``opacity`` = sigmoid of the
    stored logit, ``scale`` = exp of the stored log scales (file units), ``rotation`` = the normalised
    ``rot_0..3`` quaternion (w first), ``f_dc`` and ``f_rest``; an integer ``gs_class`` column is kept.
    A plain cloud has none of them and gets an empty table."""
    out: dict[str, np.ndarray] = {}
    if "opacity" in table:
        out[OPACITY] = sigmoid(table["opacity"][0])
    scales = _numbered(table, "scale_")
    if len(scales) == 3:
        out[SCALE] = np.exp(np.clip(np.stack([table[k][0] for k in scales], 1), -700, 700))
    rot = _numbered(table, "rot_")
    if len(rot) == 4:
        q = np.stack([table[k][0] for k in rot], 1)
        norm = np.linalg.norm(q, axis=1, keepdims=True)
        if np.any(norm == 0):
            raise fail(path, f"{int(np.count_nonzero(norm == 0))} Gaussians have an all-zero rotation")
        out[ROTATION] = q / norm
    dc = _numbered(table, "f_dc_")
    if len(dc) == 3:
        out[F_DC] = np.stack([table[k][0] for k in dc], 1)
    rest = _numbered(table, "f_rest_")
    if rest:
        out[F_REST] = np.stack([table[k][0] for k in rest], 1)
    if GS_CLASS in table:
        out[GS_CLASS] = table[GS_CLASS][0].astype(np.int64)
    for name, values in out.items():
        if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
            raise fail(path, f"3DGS attribute {name!r} holds NaN or infinite values")
    return out


# --------------------------------------------------------------------------------------------------------
# Faces
# --------------------------------------------------------------------------------------------------------


def face_polygons(path: Path, data: bytes, header: PlyHeader) -> list[Polygon]:
    """The polygons of the ``face`` element (empty without one), each checked to have ≥ 3 indices."""
    k = next((i for i, e in enumerate(header.elements) if e.name == "face"), None)
    if k is None or header.elements[k].count == 0:
        return []
    reader = _ascii_faces if header.fmt == "ascii" else _binary_faces
    polygons = reader(path, data, header, k)
    for where, indices in polygons:
        if len(indices) < 3:
            raise fail(path, f"{where}: a face has {len(indices)} vertex indices, expected ≥ 3")
    return polygons


def _index_property(path: Path, element: PlyElement) -> int:
    """Position of the face element's ``vertex_indices`` (or ``vertex_index``) integer list property."""
    for k, p in enumerate(element.properties):
        if p.name in ("vertex_indices", "vertex_index") and p.count_code is not None:
            if p.code[0] not in "iu":
                raise fail(path, f"PLY face property {p.name!r} holds non-integer values ({p.code})")
            return k
    raise fail(path, "PLY 'face' element has no 'vertex_indices' list property")


def ints(path: Path, where: str, tokens: list[str]) -> list[int]:
    """The tokens as integers; the first that is not one is named."""
    out = []
    for token in tokens:
        if not (token.isascii() and token.lstrip("+-").isdigit()):
            raise fail(path, f"{where}: {token!r} is not an integer")
        out.append(int(token))
    return out


def _ascii_faces(path: Path, data: bytes, header: PlyHeader, k: int) -> list[Polygon]:
    face = header.elements[k]
    which = _index_property(path, face)
    skip = sum(e.count for e in header.elements[:k])
    body = data[header.body_start :].decode("latin-1")
    lines = body.split("\n", skip + face.count)[skip : skip + face.count]
    if len(lines) < face.count or not lines[-1].strip():
        raise fail(path, f"truncated: the header declares {face.count} faces, the file holds fewer")
    polygons = []
    for n, line in enumerate(lines):
        where, tokens, pos = f"line {header.n_lines + skip + n + 1}", line.split(), 0
        for j, prop in enumerate(face.properties):
            if pos >= len(tokens):
                raise fail(path, f"{where}: the face ends before its property {prop.name!r}")
            size = 1 if prop.count_code is None else 1 + ints(path, where, tokens[pos : pos + 1])[0]
            if size < 1:
                raise fail(path, f"{where}: property {prop.name!r} has a negative list length")
            if pos + size > len(tokens):
                raise fail(path, f"{where}: the face ends early (property {prop.name!r})")
            if j == which:
                polygons.append((where, ints(path, where, tokens[pos + 1 : pos + size])))
            pos += size
    return polygons


def _binary_faces(path: Path, data: bytes, header: PlyHeader, k: int) -> list[Polygon]:
    face = header.elements[k]
    which = _index_property(path, face)
    endian = header.endian
    offset = header.body_start
    for element in header.elements[:k]:
        offset = skip_binary_element(path, data, offset, element, endian)
    prop = face.properties[which]
    if len(face.properties) == 1:  # the common layout: try all-triangles in one read
        dtype = np.dtype([("n", endian + str(prop.count_code)), ("i", endian + prop.code, (3,))])
        if offset + face.count * dtype.itemsize <= len(data):
            arr = np.frombuffer(data, dtype=dtype, count=face.count, offset=offset)
            if np.all(arr["n"] == 3):
                return [(f"face {n}", row) for n, row in enumerate(arr["i"].astype(np.int64).tolist())]
    polygons = []
    for n in range(face.count):
        where = f"face {n} of {face.count}"
        for j, p in enumerate(face.properties):
            size = np.dtype(p.code).itemsize
            if p.count_code is None:
                offset += size
                continue
            count_fmt = endian + _STRUCT_CODES[p.count_code]
            count = _list_length(path, data, offset, count_fmt, where)
            offset += struct.calcsize(count_fmt)
            if offset + count * size > len(data):
                raise fail(path, f"truncated inside {where}")
            if j == which:
                values = np.frombuffer(data, dtype=endian + p.code, count=count, offset=offset)
                polygons.append((f"face {n}", values.astype(np.int64).tolist()))
            offset += count * size
    return polygons
