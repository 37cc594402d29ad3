"""Tests of the readers in regbench.datasets.io: every format on tiny generated files and on shared data."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from regbench.datasets.io.clouds import read_cloud
from regbench.datasets.io.matrices import read_info, read_log, read_matrix, rigid_transform
from regbench.errors import PairLoadError
from regbench.geometry import rigid_defect

from ..conftest import shared

RNG = np.random.default_rng(7)
PTS = RNG.uniform(-1, 1, size=(5, 3)).astype(np.float32).astype(np.float64)
NRM = np.tile([0.0, 0.0, 1.0], (5, 1))
RGB8 = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30], [128, 128, 128]], dtype=np.uint8)


# --------------------------------------------------------------------------------------------------------
# Tiny writers for fixtures
# --------------------------------------------------------------------------------------------------------


def write_ply(
    path: Path,
    fmt: str,
    points: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    faces_before: bool = False,
) -> Path:
    """A PLY with a vertex element and a face element (list uchar int) before or after it."""
    faces = [(0, 1, 2), (1, 2, 3, 4)]
    props = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    if normals is not None:
        props += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    if colors is not None:
        props += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    ply_name = {"f4": "float", "u1": "uchar"}
    vertex_header = [f"element vertex {len(points)}"] + [f"property {ply_name[t]} {n}" for n, t in props]
    face_header = [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    blocks = [face_header, vertex_header] if faces_before else [vertex_header, face_header]
    header = ["ply", f"format {fmt} 1.0", "comment made by a test", *blocks[0], *blocks[1], "end_header"]
    columns = [points] + [a for a in (normals, colors) if a is not None]
    if fmt == "ascii":
        vlines = [
            " ".join(f"{v:.9g}" for v in np.concatenate([c[k] for c in columns])) for k in range(len(points))
        ]
        flines = [" ".join(str(v) for v in (len(f), *f)) for f in faces]
        body_lines = flines + vlines if faces_before else vlines + flines
        path.write_text("\n".join(header + body_lines) + "\n")
        return path
    endian = "<" if fmt == "binary_little_endian" else ">"
    table = np.zeros(len(points), dtype=[(n, endian + t) for n, t in props])
    for k, axis in enumerate("xyz"):
        table[axis] = points[:, k]
    if normals is not None:
        for k, axis in enumerate(("nx", "ny", "nz")):
            table[axis] = normals[:, k]
    if colors is not None:
        for k, axis in enumerate(("red", "green", "blue")):
            table[axis] = colors[:, k]
    face_bytes = b"".join(struct.pack(f"{endian}B{len(f)}i", len(f), *f) for f in faces)
    body = face_bytes + table.tobytes() if faces_before else table.tobytes() + face_bytes
    path.write_bytes(("\n".join(header) + "\n").encode() + body)
    return path


def pack_rgb(rgb8: np.ndarray) -> np.ndarray:
    """uint32 0x00RRGGBB viewed as float32, as PCL stores rgb."""
    packed = (rgb8[:, 0].astype(np.uint32) << 16) | (rgb8[:, 1].astype(np.uint32) << 8) | rgb8[:, 2]
    return packed.astype(np.uint32).view(np.float32)


def write_pcd(path: Path, mode: str, points: np.ndarray, *, normals: bool = True, rgb: bool = True) -> Path:
    """A PCD v0.7 with x y z [normal_x normal_y normal_z] [rgb], all float32."""
    fields = (
        ["x", "y", "z"] + (["normal_x", "normal_y", "normal_z"] if normals else []) + (["rgb"] if rgb else [])
    )
    n = len(points)
    header = [
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS " + " ".join(fields),
        "SIZE " + " ".join("4" for _ in fields),
        "TYPE " + " ".join("F" for _ in fields),
        "COUNT " + " ".join("1" for _ in fields),
        f"WIDTH {n}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {n}",
        f"DATA {mode}",
    ]
    table = np.zeros(n, dtype=[(f, "<f4") for f in fields])
    for k, axis in enumerate("xyz"):
        table[axis] = points[:, k]
    if normals:
        for k, axis in enumerate(("normal_x", "normal_y", "normal_z")):
            table[axis] = NRM[:n, k]
    if rgb:
        table["rgb"] = pack_rgb(RGB8[:n])
    head = ("\n".join(header) + "\n").encode()
    if mode == "ascii":
        rows = [" ".join(f"{float(table[f][k]):.9g}" for f in fields) for k in range(n)]
        path.write_bytes(head + ("\n".join(rows) + "\n").encode())
    else:
        path.write_bytes(head + table.tobytes())
    return path


# --------------------------------------------------------------------------------------------------------
# Formats on generated files
# --------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("faces_before", [False, True])
def test_ply_formats_read_xyz_normals_and_uchar_colours(tmp_path: Path, fmt: str, faces_before: bool) -> None:
    path = write_ply(tmp_path / "c.ply", fmt, PTS, normals=NRM, colors=RGB8, faces_before=faces_before)
    cloud = read_cloud(path)
    np.testing.assert_allclose(cloud.points, PTS, rtol=0, atol=1e-7)
    np.testing.assert_allclose(cloud.normals, NRM)
    np.testing.assert_allclose(cloud.colors, RGB8 / 255.0)


def test_ply_float_colours_are_kept(tmp_path: Path) -> None:
    header = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\n"
    header += "property float red\nproperty float green\nproperty float blue\nend_header\n"
    path = tmp_path / "f.ply"
    path.write_text(header + "0 0 0 0.25 0.5 1\n1 1 1 0 0 0\n")
    np.testing.assert_allclose(read_cloud(path).colors, [[0.25, 0.5, 1.0], [0.0, 0.0, 0.0]])


def test_ply_xyz_only_has_no_normals_or_colours(tmp_path: Path) -> None:
    cloud = read_cloud(write_ply(tmp_path / "c.ply", "binary_little_endian", PTS))
    assert cloud.normals is None and cloud.colors is None


def test_unit_scale_multiplies_points_only(tmp_path: Path) -> None:
    path = write_ply(tmp_path / "c.ply", "ascii", PTS, normals=NRM)
    cloud = read_cloud(path, unit_scale=0.001)
    np.testing.assert_allclose(cloud.points, PTS * 0.001, atol=1e-10)
    np.testing.assert_allclose(cloud.normals, NRM)


@pytest.mark.parametrize("mode", ["ascii", "binary"])
def test_pcd_modes_read_normals_and_packed_rgb(tmp_path: Path, mode: str) -> None:
    cloud = read_cloud(write_pcd(tmp_path / "c.pcd", mode, PTS))
    np.testing.assert_allclose(cloud.points, PTS, atol=1e-7)
    np.testing.assert_allclose(cloud.normals, NRM)
    np.testing.assert_allclose(cloud.colors, RGB8 / 255.0)


def test_pcd_padding_fields_and_counts(tmp_path: Path) -> None:
    # PCL pads with repeated "_" fields; a COUNT > 1 field is a sub-array.
    header = (
        "VERSION 0.7\nFIELDS x y z _ _ hist\nSIZE 4 4 4 1 1 4\nTYPE F F F U U F\nCOUNT 1 1 1 1 1 3\n"
        "WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n"
    )
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("a", "u1"), ("b", "u1"), ("h", "<f4", (3,))])
    table = np.zeros(2, dtype=dtype)
    table["x"], table["y"], table["z"] = [1, 2], [3, 4], [5, 6]
    path = tmp_path / "pad.pcd"
    path.write_bytes(header.encode() + table.tobytes())
    np.testing.assert_allclose(read_cloud(path).points, [[1, 3, 5], [2, 4, 6]])


@pytest.mark.parametrize("suffix", [".xyz", ".txt", ".pts"])
def test_text_columns_xyz_and_normals(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"c{suffix}"
    path.write_text(
        "# x y z nx ny nz\n" + "\n".join(" ".join(f"{v:.17g}" for v in r) for r in np.hstack([PTS, NRM]))
    )
    cloud = read_cloud(path)
    np.testing.assert_allclose(cloud.points, PTS)
    np.testing.assert_allclose(cloud.normals, NRM)
    path.write_text("\n".join(" ".join(f"{v:.17g}" for v in r) for r in PTS) + "\n")
    assert read_cloud(path).normals is None


def test_pts_count_line_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "c.pts"
    path.write_text("2\n0 0 0\n1 2 3\n")
    np.testing.assert_allclose(read_cloud(path).points, [[0, 0, 0], [1, 2, 3]])


@pytest.mark.parametrize("cols", [3, 6])
def test_npy_xyz_and_xyz_normals(tmp_path: Path, cols: int) -> None:
    path = tmp_path / "c.npy"
    np.save(path, np.hstack([PTS, NRM])[:, :cols].astype(np.float32))
    cloud = read_cloud(path)
    np.testing.assert_allclose(cloud.points, PTS, atol=1e-7)
    assert (cloud.normals is not None) == (cols == 6)


# --------------------------------------------------------------------------------------------------------
# Error paths: PairLoadError naming the file
# --------------------------------------------------------------------------------------------------------


def assert_names(exc: pytest.ExceptionInfo[PairLoadError], path: Path, *words: str) -> None:
    assert path.name in str(exc.value)
    assert exc.value.path == str(path)
    for word in words:
        assert word in str(exc.value)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(PairLoadError) as exc:
        read_cloud(tmp_path / "nope.ply")
    assert_names(exc, tmp_path / "nope.ply", "no such file")


def test_unknown_suffix(tmp_path: Path) -> None:
    path = tmp_path / "c.las"
    path.write_text("x")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "unknown point-cloud format", ".las")


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("faces_before", [False, True])
def test_truncated_binary_ply(tmp_path: Path, fmt: str, faces_before: bool) -> None:
    path = write_ply(tmp_path / "t.ply", fmt, PTS, faces_before=faces_before)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - (30 if faces_before else 40)])
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "truncated")


def test_truncated_ascii_ply(tmp_path: Path) -> None:
    path = write_ply(tmp_path / "t.ply", "ascii", PTS)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-4]) + "\n")  # drop both faces and two vertices
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "truncated", "5 vertices")


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("not a ply\n", ["not a PLY"]),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n", ["end_header"]),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty flot x\nend_header\n0\n", ["header line 4"]),
        ("ply\nformat ascii 1.0\nwhatever\nend_header\n", ["header line 3"]),
        ("ply\nformat weird 1.0\nelement vertex 1\nend_header\n", ["header line 2"]),
        ("ply\nformat ascii 1.0\nelement face 0\nproperty list uchar int v\nend_header\n", ["no 'vertex'"]),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
            ["x, y or z"],
        ),
    ],
)
def test_bad_ply_header(tmp_path: Path, text: str, words: list[str]) -> None:
    path = tmp_path / "bad.ply"
    path.write_text(text)
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, *words)


def test_ascii_ply_wrong_column_count_names_line(tmp_path: Path) -> None:
    path = write_ply(tmp_path / "w.ply", "ascii", PTS)
    lines = path.read_text().splitlines()
    k = lines.index("end_header") + 3  # the third vertex
    lines[k] += " 7"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, f"line {k + 1}", "has 4 values, expected 3")


def test_ascii_ply_non_numeric_value(tmp_path: Path) -> None:
    path = write_ply(tmp_path / "w.ply", "ascii", PTS)
    path.write_text(
        path.read_text()
        .replace("end_header\n", "end_header\nfoo 1 2\n", 1)
        .replace("element vertex 5", "element vertex 6")
    )
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "'foo' is not a number")


def nan_points() -> np.ndarray:
    pts = PTS.copy()
    pts[[0, 2, 4], 1] = [np.nan, np.inf, np.nan]
    return pts


@pytest.mark.parametrize(
    "write",
    [
        lambda p: write_ply(p.with_suffix(".ply"), "ascii", nan_points()),
        lambda p: write_ply(p.with_suffix(".ply"), "binary_little_endian", nan_points()),
        lambda p: write_pcd(p.with_suffix(".pcd"), "binary", nan_points()),
        lambda p: write_pcd(p.with_suffix(".pcd"), "ascii", nan_points()),
        lambda p: (np.save(p.with_suffix(".npy"), nan_points()), p.with_suffix(".npy"))[1],
    ],
    ids=["ply-ascii", "ply-binary", "pcd-binary", "pcd-ascii", "npy"],
)
def test_nan_points_are_rejected_not_dropped(tmp_path: Path, write) -> None:
    path = write(tmp_path / "nan")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "points have NaN")


def test_nan_normals_are_rejected(tmp_path: Path) -> None:
    normals = NRM.copy()
    normals[1] = np.nan
    path = write_ply(tmp_path / "n.ply", "binary_little_endian", PTS, normals=normals)
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "normals have NaN")


@pytest.mark.parametrize(
    "write",
    [
        lambda p: write_ply(p.with_suffix(".ply"), "ascii", np.zeros((0, 3))),
        lambda p: write_ply(p.with_suffix(".ply"), "binary_big_endian", np.zeros((0, 3))),
        lambda p: write_pcd(p.with_suffix(".pcd"), "binary", np.zeros((0, 3))),
        lambda p: (np.save(p.with_suffix(".npy"), np.zeros((0, 3))), p.with_suffix(".npy"))[1],
        lambda p: (p.with_suffix(".xyz").write_text("# nothing\n"), p.with_suffix(".xyz"))[1],
    ],
    ids=["ply-ascii", "ply-binary", "pcd", "npy", "xyz"],
)
def test_empty_cloud_is_an_error(tmp_path: Path, write) -> None:
    path = write(tmp_path / "empty")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "the cloud is empty")


def test_pcd_binary_compressed_is_a_clear_error(tmp_path: Path) -> None:
    path = write_pcd(tmp_path / "c.pcd", "binary", PTS)
    path.write_bytes(path.read_bytes().replace(b"DATA binary", b"DATA binary_compressed"))
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "binary_compressed")


def test_truncated_binary_pcd(tmp_path: Path) -> None:
    path = write_pcd(tmp_path / "c.pcd", "binary", PTS)
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "truncated")


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\n", ["no 'DATA'"]),
        ("FIELDS x y z\nSIZE 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n", ["SIZE/TYPE/COUNT"]),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nBOGUS 1\nDATA ascii\n1 2 3\n", ["header line 5"]),
        ("FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n", ["x, y or z"]),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\nDATA ascii\n1 2 3\n", ["truncated"]),
        ("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3 4\n", ["line 6", "expected 3"]),
    ],
)
def test_bad_pcd(tmp_path: Path, text: str, words: list[str]) -> None:
    path = tmp_path / "bad.pcd"
    path.write_text(text)
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, *words)


def test_text_wrong_column_count_names_line(tmp_path: Path) -> None:
    path = tmp_path / "c.xyz"
    path.write_text("0 0 0\n1 1 1\n# comment\n2 2\n")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "line 4", "expected 3")
    path.write_text("0 0 0 1\n")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "line 1", "4 columns")


@pytest.mark.parametrize("shape", [(4, 4), (5,), (3, 3, 3)])
def test_npy_wrong_shape(tmp_path: Path, shape: tuple[int, ...]) -> None:
    path = tmp_path / "c.npy"
    np.save(path, np.zeros(shape))
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "shape")


def test_npy_corrupt(tmp_path: Path) -> None:
    path = tmp_path / "c.npy"
    path.write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(PairLoadError) as exc:
        read_cloud(path)
    assert_names(exc, path, "not a readable .npy")


# --------------------------------------------------------------------------------------------------------
# Matrices, .log and .info
# --------------------------------------------------------------------------------------------------------


def test_read_matrix_any_layout(tmp_path: Path) -> None:
    path = tmp_path / "T.txt"
    path.write_text("# pose\n1 0 0 0.5\n0 1 0 0\n0,0,1,0\n0 0 0 1\n")
    np.testing.assert_allclose(read_matrix(path)[0], [1, 0, 0, 0.5])
    path.write_text(" ".join(str(v) for v in np.eye(4).ravel()))
    np.testing.assert_allclose(read_matrix(path), np.eye(4))


def test_read_matrix_errors(tmp_path: Path) -> None:
    path = tmp_path / "T.txt"
    path.write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0\n")
    with pytest.raises(PairLoadError) as exc:
        read_matrix(path)
    assert_names(exc, path, "15 numbers")
    path.write_text("1 0 0 0\n0 1 x 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(PairLoadError) as exc:
        read_matrix(path)
    assert_names(exc, path, "line 2", "'x'")
    with pytest.raises(PairLoadError) as exc:
        read_matrix(tmp_path / "none.txt")
    assert_names(exc, tmp_path / "none.txt")


def log_text(blocks: list[tuple[int, int, np.ndarray]]) -> str:
    out = []
    for i, j, M in blocks:
        out.append(f"{i}\t {j}\t 60\t")
        out += ["\t".join(f"{v: .8e}" for v in row) for row in M]
    return "\n".join(out) + "\n"


def test_read_log_and_info(tmp_path: Path) -> None:
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    path = tmp_path / "gt.log"
    path.write_text(log_text([(0, 1, T), (3, 7, np.eye(4))]))
    blocks = read_log(path)
    assert [(i, j, n) for i, j, n, _ in blocks] == [(0, 1, 60), (3, 7, 60)]
    np.testing.assert_allclose(blocks[0][3], T)
    info = tmp_path / "gt.info"
    info.write_text(log_text([(0, 1, np.eye(6) * 5)]))
    ((i, j, _, M),) = read_info(info)
    assert (i, j) == (0, 1) and M.shape == (6, 6) and M[0, 0] == 5


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", ["line 1", "'i j n'"]),
        ("0 1 2\n1 0 0 0\n0 1 0 0\n", ["line 1", "ends early"]),
        ("0 1 2\n1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n", ["line 3", "expected 4 numbers"]),
        ("0 1 2\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 one\n", ["line 5", "'one'"]),
    ],
)
def test_read_log_errors_name_file_and_line(tmp_path: Path, text: str, words: list[str]) -> None:
    path = tmp_path / "gt.log"
    path.write_text(text)
    with pytest.raises(PairLoadError) as exc:
        read_log(path)
    assert_names(exc, path, *words)


def test_rigid_transform_projects_rounding_and_rejects_the_rest() -> None:
    c, s = np.cos(0.3), np.sin(0.3)
    T = np.array([[c, -s, 0, 1], [s, c, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    rounded = np.round(T, 4)
    assert rigid_defect(rounded) is not None  # the core's 1e-6 check rejects rounded text
    fixed = rigid_transform(rounded, "gt")
    assert rigid_defect(fixed) is None
    np.testing.assert_allclose(fixed, T, atol=1e-4)
    with pytest.raises(PairLoadError, match=r"gt: has a reflection"):
        rigid_transform(np.diag([1.0, 1.0, -1.0, 1.0]), "gt")
    with pytest.raises(PairLoadError, match=r"gt: has a rotation block that is not orthonormal"):
        rigid_transform(np.diag([1.1, 1.0, 1.0, 1.0]), "gt")
    with pytest.raises(PairLoadError, match=r"init: has bottom row"):
        rigid_transform(np.ones((4, 4)), "init")


# --------------------------------------------------------------------------------------------------------
# Real files in ../shared/data
# --------------------------------------------------------------------------------------------------------


def test_stanford_ascii_ply_skips_range_grid() -> None:
    path = shared("stanford-bunny-scans/data/bun000.ply")
    assert b"element range_grid 204800" in path.read_bytes()[:2000]
    cloud = read_cloud(path)
    assert len(cloud) == 40256
    np.testing.assert_allclose(cloud.points[0], [-0.06325, 0.0359793, 0.0420873], rtol=1e-6)
    assert cloud.bbox_extent() < 0.2  # metres: the bunny is ~15 cm


@pytest.mark.parametrize(
    ("rel", "n"),
    [
        ("fmr-data/src0.ply", 258342),
        ("modelnet40-samples/open3d_bathtub_0154.ply", 1494),
        ("stanford-bunny-scans/data/bun045.ply", 40097),
        ("pcl-bunny-pcd/bun0.pcd", 397),
        ("pcl-bunny-pcd/bun4.pcd", 361),
        ("open3d-feature-matching/cloud_bin_0.pcd", 3903),
    ],
)
def test_real_files_match_open3d(rel: str, n: int) -> None:
    o3d = pytest.importorskip("open3d")
    path = shared(rel)
    cloud = read_cloud(path)
    ref = o3d.io.read_point_cloud(str(path))
    assert len(cloud) == n == len(ref.points)
    np.testing.assert_allclose(cloud.points, np.asarray(ref.points), rtol=0, atol=1e-7)
    assert (cloud.normals is not None) == ref.has_normals()
    if ref.has_normals():
        np.testing.assert_allclose(cloud.normals, np.asarray(ref.normals), atol=1e-7)
    assert (cloud.colors is not None) == ref.has_colors()
    if ref.has_colors():
        np.testing.assert_allclose(cloud.colors, np.asarray(ref.colors), atol=1e-7)


def test_pcl_bun0_has_normals() -> None:
    cloud = read_cloud(shared("pcl-bunny-pcd/bun0.pcd"))
    assert len(cloud) == 397 and cloud.normals is not None
    np.testing.assert_allclose(np.linalg.norm(cloud.normals, axis=1), 1.0, atol=1e-4)


def test_open3d_binary_pcd_packed_rgb() -> None:
    cloud = read_cloud(shared("open3d-feature-matching/cloud_bin_0.pcd"))
    assert len(cloud) == 3903 and cloud.colors is not None and cloud.normals is not None
    assert cloud.colors.min() >= 0.0 and cloud.colors.max() <= 1.0 and np.ptp(cloud.colors) > 0.1


def test_real_npy_fragment() -> None:
    path = shared("3dmatch-redkitchen-predator/cloud_bin_21.npy")
    cloud = read_cloud(path)
    assert len(cloud) == 25337
    np.testing.assert_array_equal(cloud.points, np.load(path))


def test_real_gt_log_and_info() -> None:
    folder = shared("3dmatch-redkitchen-predator/benchmark_3DMatch_7-scenes-redkitchen")
    blocks = read_log(folder / "gt.log")
    infos = read_info(folder / "gt.info")
    assert len(blocks) == len(infos) == 506
    assert [b[:3] for b in blocks] == [b[:3] for b in infos]
    # Real GT is not orthonormal to 1e-6; rigid_transform must still accept every block.
    assert all(rigid_defect(rigid_transform(T, "gt")) is None for *_, T in blocks)
