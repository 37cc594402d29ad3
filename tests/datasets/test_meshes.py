"""Tests of regbench.datasets.io.meshes (OFF/OBJ/PLY meshes on tiny hand-written files and the shared data)
and of the two samplers in regbench.datasets.gen.sampling."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from regbench.datasets.gen.sampling import sample_surface, sample_vertices
from regbench.datasets.io.meshes import MESH_SUFFIXES, read_mesh
from regbench.errors import PairLoadError

from ..conftest import shared

CUBE_V = np.array([[x, y, z] for x in (0.0, 2.0) for y in (0.0, 2.0) for z in (0.0, 2.0)])
#: The six faces of CUBE_V as quads (outward winding is not checked anywhere).
CUBE_QUADS = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]


def cube_off(path: Path, *, header: str = "OFF\n8 6 0\n") -> Path:
    vertices = "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in CUBE_V)
    faces = "".join("4 " + " ".join(map(str, q)) + "\n" for q in CUBE_QUADS)
    path.write_text(header + vertices + faces)
    return path


def fan(polygons: list[tuple[int, ...]]) -> np.ndarray:
    return np.array([(p[0], p[j], p[j + 1]) for p in polygons for j in range(1, len(p) - 1)])


# --------------------------------------------------------------------------------------------------------
# OFF
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "header",
    ["OFF\n8 6 0\n", "OFF8 6 0\n", "OFF 8 6 0\n", "# made by hand\nOFF\n\n# counts\n8 6\n", "COFF\n8 6 0\n"],
)
def test_off_headers_and_quads(tmp_path: Path, header: str) -> None:
    vertices, faces = read_mesh(cube_off(tmp_path / "cube.off", header=header))
    assert vertices.dtype == np.float64 and faces.dtype == np.int64
    np.testing.assert_array_equal(vertices, CUBE_V)
    np.testing.assert_array_equal(faces, fan(CUBE_QUADS))
    assert faces.shape == (12, 3)


def test_off_crlf_comments_pentagon_and_colours(tmp_path: Path) -> None:
    text = (
        "OFF\r\n5 2 0\r\n0 0 0\r\n1 0 0 # a comment after a vertex\r\n2 1 0\r\n1 2 0\r\n0 1 0\r\n"
        "5 0 1 2 3 4\r\n3 0 1 2 255 0 0\r\n"
    )
    path = tmp_path / "penta.off"
    path.write_bytes(text.encode())
    vertices, faces = read_mesh(path)
    assert vertices.shape == (5, 3)
    np.testing.assert_array_equal(faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [0, 1, 2]])


@pytest.mark.parametrize(
    "text,message",
    [
        ("PLY\n1 0 0\n0 0 0\n", "line 1: expected an 'OFF' header, found 'PLY'"),
        ("OFF\n3 1\n0 0 0\n1 0 0\n", "truncated: the header declares 3 vertices and 1 faces"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0 7\n0 1 0\n3 0 1 2\n", "line 4: a vertex has 4 values, expected 3"),
        ("OFF\n3 1 0\n0 0 0\n1 zero 0\n0 1 0\n3 0 1 2\n", "line 4: 'zero' is not a number"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n", "line 6: vertex index 3 is out of range"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n", "line 6: a face needs ≥ 3 vertex indices"),
        ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n", "line 6: '1.5' is not an integer"),
        ("OFF\nthree 1 0\n", "line 2: 'three' is not an integer"),
        ("OFF\n3\n", "line 2: expected the counts"),
        ("OFF\n0 0 0\n", "the mesh has no vertices"),
        ("OFF\n1 0 0\nnan 0 0\n", "1 of 1 vertices have NaN or infinite coordinates"),
    ],
)
def test_off_errors_name_file_and_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.off"
    path.write_text(text)
    with pytest.raises(PairLoadError) as info:
        read_mesh(path)
    assert str(path) in str(info.value) and message in str(info.value)
    assert info.value.path == str(path)


# --------------------------------------------------------------------------------------------------------
# OBJ
# --------------------------------------------------------------------------------------------------------


def test_obj_references_and_negative_indices(tmp_path: Path) -> None:
    text = "# obj\no cube\n" + "".join(f"v {x:g} {y:g} {z:g}\n" for x, y, z in CUBE_V) + "vn 0 0 1\n"
    text += "f 1/1/1 2/2/1 4/3/1 3//1\nf -4 -2 -1 -3\ns off\nf 1 5 6 2\n"
    path = tmp_path / "cube.obj"
    path.write_text(text)
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices, CUBE_V)
    np.testing.assert_array_equal(faces, fan([(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1)]))


def test_obj_errors_name_the_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(PairLoadError, match=r"bad\.obj: line 4: vertex index 8 is out of range"):
        read_mesh(path)
    path.write_text("v 0 0\n")
    with pytest.raises(PairLoadError, match="line 1: a vertex has 2 values"):
        read_mesh(path)


# --------------------------------------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------------------------------------


def write_ply_mesh(
    path: Path, fmt: str, polygons: list[tuple[int, ...]], *, faces_first: bool = False, flags: bool = False
) -> Path:
    """A PLY mesh of CUBE_V: vertex (float xyz) and face (uchar-int list, optional uchar flags) elements."""
    vertex_header = ["element vertex 8", "property float x", "property float y", "property float z"]
    face_header = [f"element face {len(polygons)}", "property list uchar int vertex_indices"]
    if flags:
        face_header.append("property uchar flags")
    blocks = [face_header, vertex_header] if faces_first else [vertex_header, face_header]
    header = "\n".join(["ply", f"format {fmt} 1.0", *blocks[0], *blocks[1], "end_header"]) + "\n"
    if fmt == "ascii":
        vertex_body = "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in CUBE_V).encode()
        extra = " 7" if flags else ""
        face_body = "".join(f"{len(p)} {' '.join(map(str, p))}{extra}\n" for p in polygons).encode()
    else:
        e = "<" if fmt == "binary_little_endian" else ">"
        vertex_body = b"".join(struct.pack(e + "3f", *v) for v in CUBE_V)
        face_body = b"".join(
            struct.pack(e + f"B{len(p)}i", len(p), *p) + (struct.pack("B", 7) if flags else b"")
            for p in polygons
        )
    bodies = [face_body, vertex_body] if faces_first else [vertex_body, face_body]
    path.write_bytes(header.encode() + bodies[0] + bodies[1])
    return path


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("faces_first", [False, True])
@pytest.mark.parametrize("flags", [False, True])
def test_ply_faces_every_encoding(tmp_path: Path, fmt: str, faces_first: bool, flags: bool) -> None:
    path = write_ply_mesh(tmp_path / "cube.ply", fmt, CUBE_QUADS, faces_first=faces_first, flags=flags)
    vertices, faces = read_mesh(path)
    np.testing.assert_array_equal(vertices, CUBE_V)
    np.testing.assert_array_equal(faces, fan(CUBE_QUADS))


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_all_triangles(tmp_path: Path, fmt: str) -> None:
    triangles = [tuple(t) for t in fan(CUBE_QUADS).tolist()]
    _, faces = read_mesh(write_ply_mesh(tmp_path / "tri.ply", fmt, triangles))
    np.testing.assert_array_equal(faces, triangles)


def test_ply_without_faces_and_point_formats_give_no_faces(tmp_path: Path) -> None:
    ply = tmp_path / "cloud.ply"
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
                   "property float z\nend_header\n0 0 0\n1 2 3\n")  # fmt: skip
    xyz = tmp_path / "cloud.xyz"
    xyz.write_text("0 0 0\n1 2 3\n")
    npy = tmp_path / "cloud.npy"
    np.save(npy, np.array([[0.0, 0, 0], [1, 2, 3]]))
    for path in (ply, xyz, npy):
        vertices, faces = read_mesh(path)
        np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 2, 3]])
        assert faces.shape == (0, 3) and faces.dtype == np.int64


def test_ply_face_errors(tmp_path: Path) -> None:
    path = write_ply_mesh(tmp_path / "oob.ply", "ascii", [(0, 1, 8)])
    with pytest.raises(PairLoadError, match=r"oob\.ply: line 18: vertex index 8 is out of range"):
        read_mesh(path)
    path = write_ply_mesh(tmp_path / "oob.ply", "binary_little_endian", [(0, 1, 2), (0, 9, 1, 2)])
    with pytest.raises(PairLoadError, match="face 1: vertex index 9 is out of range"):
        read_mesh(path)
    path = write_ply_mesh(tmp_path / "cut.ply", "binary_big_endian", [(0, 1, 2, 3)] * 3)
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(PairLoadError, match=r"cut\.ply: truncated inside face 2 of 3"):
        read_mesh(path)
    path = write_ply_mesh(tmp_path / "short.ply", "ascii", [(0, 1, 2, 3)])
    path.write_text(path.read_text().replace("4 0 1 2 3", "4 0 1 2"))
    with pytest.raises(PairLoadError, match="line 18: the face ends early"):
        read_mesh(path)


def test_unknown_suffix_and_missing_file(tmp_path: Path) -> None:
    with pytest.raises(PairLoadError, match=r"unknown mesh format '\.stl'"):
        read_mesh(tmp_path / "x.stl")
    with pytest.raises(PairLoadError, match="no such file"):
        read_mesh(tmp_path / "x.off")
    assert MESH_SUFFIXES[:3] == (".off", ".obj", ".ply") and ".pcd" in MESH_SUFFIXES


# --------------------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------------------


def test_sample_vertices_without_replacement_when_enough() -> None:
    vertices = np.arange(10, dtype=np.float64).repeat(3).reshape(10, 3)
    out = sample_vertices(vertices, 10, np.random.default_rng(0))
    assert out.shape == (10, 3) and len(np.unique(out[:, 0])) == 10
    out = sample_vertices(vertices, 4, np.random.default_rng(0))
    assert len(np.unique(out[:, 0])) == 4
    np.testing.assert_array_equal(out, sample_vertices(vertices, 4, np.random.default_rng(0)))


def test_sample_vertices_balanced_repeats_when_short() -> None:
    vertices = np.arange(7, dtype=np.float64)[:, None].repeat(3, axis=1)
    out = sample_vertices(vertices, 24, np.random.default_rng(1))
    counts = np.bincount(out[:, 0].astype(int), minlength=7)
    assert counts.sum() == 24 and set(counts.tolist()) <= {3, 4}


def test_sample_surface_lies_on_the_mesh_and_weights_by_area() -> None:
    faces = fan(CUBE_QUADS)
    pts = sample_surface(CUBE_V, faces, 3000, np.random.default_rng(2))
    assert pts.shape == (3000, 3)
    assert np.all(pts >= -1e-12) and np.all(pts <= 2 + 1e-12)
    on_face = np.min(np.minimum(np.abs(pts), np.abs(pts - 2)), axis=1)
    assert on_face.max() < 1e-12
    # Two triangles of areas 1 and 3: the samples split about 1 : 3; each triangle's mean is its centroid.
    vertices = np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [10, 0, 0], [13, 0, 0], [10, 2, 0]])
    pts = sample_surface(vertices, np.array([[0, 1, 2], [3, 4, 5]]), 20000, np.random.default_rng(3))
    big = pts[:, 0] >= 10
    assert abs(big.mean() - 0.75) < 0.015
    np.testing.assert_allclose(pts[big].mean(axis=0), [11, 2 / 3, 0], atol=0.03)
    np.testing.assert_allclose(pts[~big].mean(axis=0), [1 / 3, 2 / 3, 0], atol=0.02)


def test_sample_surface_falls_back_to_vertices() -> None:
    for faces in (np.zeros((0, 3), dtype=np.int64), np.array([[0, 0, 1]])):
        pts = sample_surface(CUBE_V, faces, 50, np.random.default_rng(4))
        assert pts.shape == (50, 3) and np.isin(pts, [0.0, 2.0]).all()


# --------------------------------------------------------------------------------------------------------
# Real files
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "rel,n_vertices,n_faces",
    [
        ("modelnet40-samples/airplane_0004.off", 16092, 35779),
        ("modelnet40-samples/airplane_0005.off", 14370, 35219),
        ("fmr-data/bed.off", 22627, 35299),
        ("modelnet40-samples/open3d_bathtub_0154.ply", 1494, 1194),
    ],
)
def test_shared_meshes(rel: str, n_vertices: int, n_faces: int) -> None:
    vertices, faces = read_mesh(shared(rel))
    assert vertices.shape == (n_vertices, 3) and faces.shape == (n_faces, 3)  # all of them are triangles
    assert faces.min() >= 0 and faces.max() < n_vertices
    assert np.isfinite(vertices).all()


def test_shared_point_cloud_ply_has_no_faces() -> None:
    vertices, faces = read_mesh(shared("fmr-data/src0.ply"))
    assert vertices.shape == (258342, 3) and faces.shape == (0, 3)
