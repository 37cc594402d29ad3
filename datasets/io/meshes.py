"""Triangle meshes: reading OFF, OBJ and PLY meshes, and sampling points from them.

:func:`read_mesh` returns vertices and triangles. OFF (``OFF`` on its own line or fused with the counts, as in
some ModelNet files: ``OFF16092 35779 0``; ``#`` comments; the ``COFF``/``NOFF``/``STOFF`` variants, whose
extra vertex columns are ignored), Wavefront OBJ (``v`` and ``f`` lines; other statements ignored) and PLY
(an optional ``face`` element with a ``vertex_indices`` list; ascii, binary little or big endian) are
read; polygons with more than three vertices are fan-triangulated. Point-cloud formats
(:data:`~regbench.datasets.readers.CLOUD_SUFFIXES`) and a PLY without faces give ``(0, 3)`` faces. Every
failure raises :class:`~regbench.errors.PairLoadError` naming the file (and the line, for text formats).
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np

from regbench.datasets.readers import (
    CLOUD_SUFFIXES,
    _fail,
    _floats,
    _numeric_lines,
    _ply_ascii_vertices,
    _ply_binary_vertices,
    _ply_columns,
    _ply_header,
    _PlyElement,
    _PlyHeader,
    _read_bytes,
    _skip_binary_element,
    _struct_code,
    read_cloud,
)

__all__ = ["MESH_SUFFIXES", "Mesh", "read_mesh", "sample_surface", "sample_vertices"]

#: (vertices (V,3) float64, faces (F,3) int64 indices into the vertices).
Mesh = tuple[np.ndarray, np.ndarray]

_OFF_KEYWORD = re.compile(r"(ST)?C?N?OFF(.*)")
_NO_FACES = np.zeros((0, 3), dtype=np.int64)


def read_mesh(path: Path | str) -> Mesh:
    """Read a mesh (or a point cloud, as a mesh without faces), dispatching on the suffix.

    Args:
        path: an ``.off``, ``.obj`` or ``.ply`` mesh, or any point-cloud file :func:`read_cloud` reads.

    Returns:
        ``(vertices, faces)``: (V,3) float64 in file units and (F,3) int64 triangles (F = 0 without faces).

    Raises:
        PairLoadError: naming the file (and line), for a missing file, unknown suffix, bad header, wrong
            column count, a face index out of range, truncated data, NaN/inf vertices or no vertices.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    reader = _MESH_READERS.get(suffix)
    if reader is None and suffix not in CLOUD_SUFFIXES:
        raise _fail(path, f"unknown mesh format {path.suffix!r} (known: {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise _fail(path, "no such file")
    if reader is None:
        return read_cloud(path).points, _NO_FACES.copy()
    vertices, faces = reader(path)
    if len(vertices) == 0:
        raise _fail(path, "the mesh has no vertices")
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise _fail(path, f"{bad} of {len(vertices)} vertices have NaN or infinite coordinates")
    return vertices, faces


# --------------------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------------------


def sample_vertices(vertices: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` of the (V,3) ``vertices`` as (n,3) float64, as PointNetLK and FMR resample a mesh.

    V ≥ n: ``n`` distinct vertices (drawn without replacement). V < n: concatenated random permutations,
    so every vertex appears ⌊n/V⌋ or ⌈n/V⌉ times (a draw with replacement, balanced), then shuffled.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    count = len(vertices)
    if count == 0:
        raise ValueError("cannot sample from zero vertices")
    if count >= n:
        return vertices[rng.choice(count, size=n, replace=False)]
    blocks = [rng.permutation(count) for _ in range(n // count)]
    blocks.append(rng.choice(count, size=n % count, replace=False))
    return vertices[rng.permutation(np.concatenate(blocks))]


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n,3) float64 points uniform on the surface of a triangle mesh (area-weighted faces, uniform
    barycentric coordinates). Without faces, or when every face has zero area, it falls back to
    :func:`sample_vertices`."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        return sample_vertices(vertices, n, rng)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    areas = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(areas.sum())
    if not total > 0:
        return sample_vertices(vertices, n, rng)
    pick = rng.choice(len(faces), size=n, p=areas / total)
    root = np.sqrt(rng.random(n))[:, None]  # sqrt: uniform in area, not clustered at the first corner
    r = rng.random(n)[:, None]
    return (1.0 - root) * a[pick] + root * (1.0 - r) * b[pick] + root * r * c[pick]


# --------------------------------------------------------------------------------------------------------
# Shared helpers
# --------------------------------------------------------------------------------------------------------


def _fan(path: Path, polygons: list[tuple[int, list[int]]], n_vertices: int) -> np.ndarray:
    """Triangles (F,3) int64 of ``(line or face number, indices)`` polygons, fan-triangulated; indices are
    checked against ``n_vertices`` (the message names the line or face)."""
    if not polygons:
        return _NO_FACES.copy()
    if all(len(p) == 3 for _, p in polygons):
        triangles = np.array([p for _, p in polygons], dtype=np.int64)
    else:
        triangles = np.array(
            [(p[0], p[j], p[j + 1]) for _, p in polygons for j in range(1, len(p) - 1)], dtype=np.int64
        ).reshape(-1, 3)
    if triangles.size and (triangles.min() < 0 or triangles.max() >= n_vertices):
        where, bad = next((w, p) for w, p in polygons if min(p) < 0 or max(p) >= n_vertices)
        index = next(i for i in bad if i < 0 or i >= n_vertices)
        message = f"vertex index {index} is out of range (the mesh has {n_vertices} vertices)"
        raise _fail(path, f"{where}: {message}")
    return triangles


def _ints(path: Path, where: str, tokens: list[str]) -> list[int]:
    try:
        return [int(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not t.lstrip("+-").isdigit())
        raise _fail(path, f"{where}: {bad!r} is not an integer") from None


# --------------------------------------------------------------------------------------------------------
# OFF
# --------------------------------------------------------------------------------------------------------


def _read_off(path: Path) -> Mesh:
    lines = _numeric_lines(path)
    if not lines:
        raise _fail(path, "is empty; expected an 'OFF' header")
    line_no, tokens = lines[0]
    match = _OFF_KEYWORD.fullmatch(tokens[0])
    if match is None:
        raise _fail(path, f"line {line_no}: expected an 'OFF' header, found {tokens[0]!r}")
    fused = match.group(2)  # counts written straight after the keyword: "OFF16092 35779 0"
    plain = tokens[0][: len(tokens[0]) - len(fused)] == "OFF"
    counts = ([fused] if fused else []) + tokens[1:]
    k = 1
    if not counts:
        if len(lines) < 2:
            raise _fail(path, "truncated: no 'vertices faces edges' counts after the OFF header")
        line_no, counts = lines[1]
        k = 2
    if len(counts) not in (2, 3):
        raise _fail(path, f"line {line_no}: expected the counts 'vertices faces edges', found {counts}")
    n_vertices, n_faces = _ints(path, f"line {line_no}", counts)[:2]
    if n_vertices < 0 or n_faces < 0:
        raise _fail(path, f"line {line_no}: negative counts {counts}")
    vertex_lines, face_lines = lines[k : k + n_vertices], lines[k + n_vertices : k + n_vertices + n_faces]
    if len(vertex_lines) < n_vertices or len(face_lines) < n_faces:
        raise _fail(
            path,
            f"truncated: the header declares {n_vertices} vertices and {n_faces} faces, the file holds "
            f"{len(vertex_lines)} vertex and {len(face_lines)} face lines",
        )
    vertices = _off_vertices(path, vertex_lines, exact=plain)
    polygons = [_off_face(path, no, toks) for no, toks in face_lines]
    return vertices, _fan(path, polygons, n_vertices)


def _off_vertices(path: Path, lines: list[tuple[int, list[str]]], *, exact: bool) -> np.ndarray:
    """(V,3) float64 of vertex lines: exactly 3 numbers in plain OFF, at least 3 in its variants."""
    for line_no, tokens in lines:
        if len(tokens) < 3 or (exact and len(tokens) != 3):
            raise _fail(path, f"line {line_no}: a vertex has {len(tokens)} values, expected 3 (x y z)")
    try:
        return np.array([tokens[:3] for _, tokens in lines], dtype=np.float64).reshape(-1, 3)
    except ValueError:
        for line_no, tokens in lines:
            _floats(path, line_no, tokens[:3])
        raise


def _off_face(path: Path, line_no: int, tokens: list[str]) -> tuple[str, list[int]]:
    """``k i1 … ik [colour]`` → (where, [i1 … ik])."""
    where = f"line {line_no}"
    (count,) = _ints(path, where, tokens[:1])
    if count < 3 or len(tokens) < 1 + count:
        raise _fail(path, f"{where}: a face needs ≥ 3 vertex indices after its count, found {tokens}")
    return where, _ints(path, where, tokens[1 : 1 + count])


# --------------------------------------------------------------------------------------------------------
# OBJ
# --------------------------------------------------------------------------------------------------------


def _read_obj(path: Path) -> Mesh:
    """``v x y z [w]`` and ``f a b c …`` (``i``, ``i/t``, ``i//n``, ``i/t/n``; negative = relative)."""
    text = _read_bytes(path).decode("utf-8", errors="replace")
    vertices: list[list[float]] = []
    polygons: list[tuple[str, list[int]]] = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        if tokens[0] == "v":
            if len(tokens) < 4:
                raise _fail(path, f"line {line_no}: a vertex has {len(tokens) - 1} values, expected ≥ 3")
            vertices.append(_floats(path, line_no, tokens[1:4]))
        elif tokens[0] == "f":
            where = f"line {line_no}"
            refs = _ints(path, where, [t.split("/", 1)[0] for t in tokens[1:]])
            if len(refs) < 3 or 0 in refs:
                raise _fail(path, f"{where}: a face needs ≥ 3 vertex references counted from 1, found {refs}")
            polygons.append((where, [r - 1 if r > 0 else len(vertices) + r for r in refs]))
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), _fan(path, polygons, len(vertices))


# --------------------------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------------------------


def _read_ply_mesh(path: Path) -> Mesh:
    data = _read_bytes(path)
    header = _ply_header(path, data)
    if "vertex" not in [e.name for e in header.elements]:
        raise _fail(path, "PLY header has no 'vertex' element")
    ascii_ply = header.fmt == "ascii"
    table = (_ply_ascii_vertices if ascii_ply else _ply_binary_vertices)(path, data, header)
    vertices = _ply_columns(path, table).points
    k = next((i for i, e in enumerate(header.elements) if e.name == "face"), None)
    if k is None or header.elements[k].count == 0:
        return vertices, _NO_FACES.copy()
    reader = _ply_ascii_faces if ascii_ply else _ply_binary_faces
    return vertices, _fan(path, reader(path, data, header, k), len(vertices))


def _index_property(path: Path, element: _PlyElement) -> int:
    """Position of the face element's ``vertex_indices`` (or ``vertex_index``) integer list property."""
    for k, p in enumerate(element.properties):
        if p.name in ("vertex_indices", "vertex_index") and p.count_code is not None:
            if p.code[0] not in "iu":
                raise _fail(path, f"PLY face property {p.name!r} holds non-integer values ({p.code})")
            return k
    raise _fail(path, "PLY 'face' element has no 'vertex_indices' list property")


def _ply_ascii_faces(path: Path, data: bytes, header: _PlyHeader, k: int) -> list[tuple[str, list[int]]]:
    face = header.elements[k]
    which = _index_property(path, face)
    skip = sum(e.count for e in header.elements[:k])
    body = data[header.body_start :].decode("latin-1")
    lines = body.split("\n", skip + face.count)[skip : skip + face.count]
    if len(lines) < face.count or not lines[-1].strip():
        raise _fail(path, f"truncated: the header declares {face.count} faces, the file holds fewer")
    polygons = []
    for n, line in enumerate(lines):
        where, tokens, pos = f"line {header.n_lines + skip + n + 1}", line.split(), 0
        for j, prop in enumerate(face.properties):
            if pos >= len(tokens):
                raise _fail(path, f"{where}: the face ends before its property {prop.name!r}")
            size = 1 if prop.count_code is None else 1 + _ints(path, where, tokens[pos : pos + 1])[0]
            if pos + size > len(tokens):
                raise _fail(path, f"{where}: the face ends early (property {prop.name!r})")
            if j == which:
                polygons.append((where, _ints(path, where, tokens[pos + 1 : pos + size])))
            pos += size
    return _checked_polygons(path, polygons)


def _ply_binary_faces(path: Path, data: bytes, header: _PlyHeader, k: int) -> list[tuple[str, list[int]]]:
    face = header.elements[k]
    which = _index_property(path, face)
    endian = {"binary_little_endian": "<", "binary_big_endian": ">"}[header.fmt]
    offset = header.body_start
    for element in header.elements[:k]:
        offset = _skip_binary_element(path, data, offset, element, endian)
    prop = face.properties[which]
    if len(face.properties) == 1:  # the common layout: try all-triangles in one read
        dtype = np.dtype([("n", endian + str(prop.count_code)), ("i", endian + prop.code, (3,))])
        if offset + face.count * dtype.itemsize <= len(data):
            arr = np.frombuffer(data, dtype=dtype, count=face.count, offset=offset)
            if np.all(arr["n"] == 3):
                return [(f"face {n}", row) for n, row in enumerate(arr["i"].astype(np.int64).tolist())]
    polygons = []
    for n in range(face.count):
        for j, p in enumerate(face.properties):
            size = np.dtype(p.code).itemsize
            if p.count_code is None:
                offset += size
                continue
            count_fmt = endian + _struct_code(p.count_code)
            try:
                (count,) = struct.unpack_from(count_fmt, data, offset)
            except struct.error:
                raise _fail(path, f"truncated inside face {n} of {face.count}") from None
            offset += struct.calcsize(count_fmt)
            if offset + count * size > len(data):
                raise _fail(path, f"truncated inside face {n} of {face.count}")
            if j == which:
                values = np.frombuffer(data, dtype=endian + p.code, count=count, offset=offset)
                polygons.append((f"face {n}", values.astype(np.int64).tolist()))
            offset += count * size
    return _checked_polygons(path, polygons)


def _checked_polygons(path: Path, polygons: list[tuple[str, list[int]]]) -> list[tuple[str, list[int]]]:
    for where, indices in polygons:
        if len(indices) < 3:
            raise _fail(path, f"{where}: a face has {len(indices)} vertex indices, expected ≥ 3")
    return polygons


_MESH_READERS: dict[str, Callable[[Path], Mesh]] = {
    ".off": _read_off,
    ".obj": _read_obj,
    ".ply": _read_ply_mesh,
}

#: Suffixes :func:`read_mesh` understands (lower case, with the dot): meshes, then point clouds.
MESH_SUFFIXES: tuple[str, ...] = (*_MESH_READERS, *(s for s in CLOUD_SUFFIXES if s not in _MESH_READERS))
