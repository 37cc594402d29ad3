"""Triangle meshes: reading OFF, OBJ and PLY meshes (sampling them is :mod:`regbench.datasets.gen.sampling`).

:func:`read_mesh` returns vertices and triangles. OFF (``OFF`` on its own line or fused with the counts, as in
some ModelNet files: ``OFF16092 35779 0``; ``#`` comments; the ``COFF``/``NOFF``/``STOFF`` variants, whose
extra vertex columns are ignored), Wavefront OBJ (``v`` and ``f`` lines; other statements ignored) and PLY
(an optional ``face`` element with a ``vertex_indices`` list; ascii, binary little or big endian) are
read; polygons with more than three vertices are fan-triangulated. Point-cloud formats
(:data:`~regbench.datasets.io.clouds.CLOUD_SUFFIXES`) and a PLY without faces give ``(0, 3)`` faces. Every
failure raises :class:`~regbench.errors.PairLoadError` naming the file (and the line, for text formats).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import numpy as np

from regbench.datasets.io.clouds import CLOUD_SUFFIXES, read_cloud
from regbench.datasets.io.common import fail, floats, numeric_lines, read_bytes
from regbench.datasets.io.ply import Polygon, face_polygons, ints, ply_columns, read_ply, vertex_table

__all__ = ["MESH_SUFFIXES", "Mesh", "read_mesh"]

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
        raise fail(path, f"unknown mesh format {path.suffix!r} (known: {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise fail(path, "no such file")
    if reader is None:
        return read_cloud(path).points, _NO_FACES.copy()
    vertices, faces = reader(path)
    if len(vertices) == 0:
        raise fail(path, "the mesh has no vertices")
    bad = int(np.count_nonzero(~np.isfinite(vertices).all(axis=1)))
    if bad:
        raise fail(path, f"{bad} of {len(vertices)} vertices have NaN or infinite coordinates")
    return vertices, faces


# --------------------------------------------------------------------------------------------------------
# Shared helpers
# --------------------------------------------------------------------------------------------------------


def _fan(path: Path, polygons: list[Polygon], n_vertices: int) -> np.ndarray:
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
        raise fail(path, f"{where}: {message}")
    return triangles


# --------------------------------------------------------------------------------------------------------
# OFF
# --------------------------------------------------------------------------------------------------------


def _read_off(path: Path) -> Mesh:
    lines = numeric_lines(path)
    if not lines:
        raise fail(path, "is empty; expected an 'OFF' header")
    line_no, tokens = lines[0]
    match = _OFF_KEYWORD.fullmatch(tokens[0])
    if match is None:
        raise fail(path, f"line {line_no}: expected an 'OFF' header, found {tokens[0]!r}")
    fused = match.group(2)  # counts written straight after the keyword: "OFF16092 35779 0"
    plain = tokens[0][: len(tokens[0]) - len(fused)] == "OFF"
    counts = ([fused] if fused else []) + tokens[1:]
    k = 1
    if not counts:
        if len(lines) < 2:
            raise fail(path, "truncated: no 'vertices faces edges' counts after the OFF header")
        line_no, counts = lines[1]
        k = 2
    if len(counts) not in (2, 3):
        raise fail(path, f"line {line_no}: expected the counts 'vertices faces edges', found {counts}")
    n_vertices, n_faces = ints(path, f"line {line_no}", counts)[:2]
    if n_vertices < 0 or n_faces < 0:
        raise fail(path, f"line {line_no}: negative counts {counts}")
    vertex_lines, face_lines = lines[k : k + n_vertices], lines[k + n_vertices : k + n_vertices + n_faces]
    if len(vertex_lines) < n_vertices or len(face_lines) < n_faces:
        raise fail(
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
            raise fail(path, f"line {line_no}: a vertex has {len(tokens)} values, expected 3 (x y z)")
    try:
        return np.array([tokens[:3] for _, tokens in lines], dtype=np.float64).reshape(-1, 3)
    except ValueError:
        for line_no, tokens in lines:
            floats(path, line_no, tokens[:3])
        raise


def _off_face(path: Path, line_no: int, tokens: list[str]) -> tuple[str, list[int]]:
    """``k i1 … ik [colour]`` → (where, [i1 … ik])."""
    where = f"line {line_no}"
    (count,) = ints(path, where, tokens[:1])
    if count < 3 or len(tokens) < 1 + count:
        raise fail(path, f"{where}: a face needs ≥ 3 vertex indices after its count, found {tokens}")
    return where, ints(path, where, tokens[1 : 1 + count])


# --------------------------------------------------------------------------------------------------------
# OBJ
# --------------------------------------------------------------------------------------------------------


def _read_obj(path: Path) -> Mesh:
    """``v x y z [w]`` and ``f a b c …`` (``i``, ``i/t``, ``i//n``, ``i/t/n``; negative = relative)."""
    text = read_bytes(path).decode("utf-8", errors="replace")
    vertices: list[list[float]] = []
    polygons: list[Polygon] = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        if tokens[0] == "v":
            if len(tokens) < 4:
                raise fail(path, f"line {line_no}: a vertex has {len(tokens) - 1} values, expected ≥ 3")
            vertices.append(floats(path, line_no, tokens[1:4]))
        elif tokens[0] == "f":
            where = f"line {line_no}"
            refs = ints(path, where, [t.split("/", 1)[0] for t in tokens[1:]])
            if len(refs) < 3 or 0 in refs:
                raise fail(path, f"{where}: a face needs ≥ 3 vertex references counted from 1, found {refs}")
            polygons.append((where, [r - 1 if r > 0 else len(vertices) + r for r in refs]))
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), _fan(path, polygons, len(vertices))


# --------------------------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------------------------


def _read_ply_mesh(path: Path) -> Mesh:
    header, data = read_ply(path)
    vertices = ply_columns(path, vertex_table(path, data, header)).points
    return vertices, _fan(path, face_polygons(path, data, header), len(vertices))


_MESH_READERS: dict[str, Callable[[Path], Mesh]] = {
    ".off": _read_off,
    ".obj": _read_obj,
    ".ply": _read_ply_mesh,
}

#: Suffixes :func:`read_mesh` understands (lower case, with the dot): meshes, then point clouds.
MESH_SUFFIXES: tuple[str, ...] = (*_MESH_READERS, *(s for s in CLOUD_SUFFIXES if s not in _MESH_READERS))
