"""The readers never trust a header: seeded mutations of valid files raise only regbench's own errors.

Each format starts from one small valid file; every case flips bytes, truncates, inserts bytes or changes a
header field (counts to 0, −1, 10²⁰, 10⁴⁰⁰⁰, non-digits; types; storage modes) and reads the result
in-process. Anything but a :class:`~regbench.errors.RegbenchError` — an OverflowError, MemoryError, a
numpy ValueError, an IndexError — fails the test, and every PairLoadError must name the file.
"""

from __future__ import annotations

import pickle
import re
import struct
import time
import tracemalloc
from collections.abc import Callable
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest

from regbench.datasets.files import FilesDataset
from regbench.datasets.io.clouds import read_cloud
from regbench.datasets.io.meshes import read_mesh
from regbench.errors import PairLoadError, RegbenchError

CASES_PER_FORMAT = 300
_POINTS = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
_FACES = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
#: Header values a mutation may put in place of a count or type.
_BAD_TOKENS = [
    "0",
    "-1",
    "1",
    "5",
    "100000000000000000000",
    "9" * 4400,
    "abc",
    "²",
    "1.5",
    "",
    "float",
    "list",
]


def _ply(fmt: str) -> bytes:
    """A tetrahedron: 4 vertices (xyz, normals, uchar colours) and 4 triangle faces."""
    header = (
        f"ply\nformat {fmt} 1.0\ncomment fuzz fixture\nelement vertex 4\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property float nx\nproperty float ny\nproperty float nz\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 4\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode()
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    if fmt == "ascii":
        rows = [
            " ".join(f"{v:g}" for v in (*p, *n)) + " 10 20 30" for p, n in zip(_POINTS, normals, strict=True)
        ]
        rows += ["3 " + " ".join(map(str, f)) for f in _FACES]
        return header + ("\n".join(rows) + "\n").encode()
    e = "<" if fmt == "binary_little_endian" else ">"
    body = b"".join(
        struct.pack(f"{e}6f3B", *p, *n, 10, 20, 30) for p, n in zip(_POINTS, normals, strict=True)
    )
    body += b"".join(struct.pack(f"{e}B3i", 3, *f) for f in _FACES)
    return header + body


def _pcd(mode: str) -> bytes:
    header = (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH 4\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA {mode}\n"
    ).encode()
    rgb = struct.unpack("<f", struct.pack("<I", 0x00102030))[0]
    if mode == "ascii":
        return header + "".join(f"{x:g} {y:g} {z:g} {rgb!r}\n" for x, y, z in _POINTS).encode()
    return header + b"".join(struct.pack("<4f", *p, rgb) for p in _POINTS)


def _xyz() -> bytes:
    return ("# x y z\n" + "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in _POINTS)).encode()


def _npy() -> bytes:
    buffer = BytesIO()
    np.lib.format.write_array(buffer, _POINTS.astype(np.float32), allow_pickle=False)
    return buffer.getvalue()


#: name → (suffix, valid bytes, header tokens a mutation may replace, whether read_mesh reads it too)
FIXTURES: dict[str, tuple[str, bytes, list[bytes], bool]] = {
    "ply-ascii": (".ply", _ply("ascii"), [b"4", b"float", b"uchar", b"int", b"ascii", b"list"], True),
    "ply-binary-le": (
        ".ply",
        _ply("binary_little_endian"),
        [b"4", b"float", b"uchar", b"int", b"list"],
        True,
    ),
    "ply-binary-be": (".ply", _ply("binary_big_endian"), [b"4", b"float", b"uchar", b"int", b"list"], True),
    "pcd-ascii": (".pcd", _pcd("ascii"), [b"4", b"1", b"F", b"ascii", b"0.7"], False),
    "pcd-binary": (".pcd", _pcd("binary"), [b"4", b"1", b"F", b"binary", b"0.7"], False),
    "xyz": (".xyz", _xyz(), [b"0", b"1", b" "], False),
    "npy": (".npy", _npy(), [b"4", b"3", b"<f4", b"False", b"'shape'"], False),
}


def _mutate(data: bytes, tokens: list[bytes], rng: np.random.Generator) -> bytes:
    """One random defect: flipped bytes, a truncation, inserted bytes or a header token replaced."""
    kind = int(rng.integers(4))
    buf = bytearray(data)
    if kind == 0:
        for _ in range(int(rng.integers(1, 5))):
            buf[int(rng.integers(len(buf)))] = int(rng.integers(256))
    elif kind == 1:
        del buf[int(rng.integers(len(buf))) :]
    elif kind == 2:
        at = int(rng.integers(len(buf) + 1))
        buf[at:at] = bytes(rng.integers(0, 256, int(rng.integers(1, 9)), dtype=np.uint8))
    else:
        token = tokens[int(rng.integers(len(tokens)))]
        starts = [m.start() for m in re.finditer(re.escape(token), data)][:40]  # header tokens first
        if starts:
            at = starts[int(rng.integers(len(starts)))]
            new = _BAD_TOKENS[int(rng.integers(len(_BAD_TOKENS)))].encode()
            buf[at : at + len(token)] = new
    return bytes(buf)


def _outcome(read: Callable[[Path], object], path: Path) -> tuple[bool, str | None]:
    """(whether ``read`` rejected the file, what went wrong: None for success or a regbench error naming
    the file, else the unexpected exception)."""
    try:
        read(path)
    except PairLoadError as exc:
        return True, None if path.name in str(exc) else f"PairLoadError without the file name: {exc}"
    except RegbenchError:
        return True, None
    except Exception as exc:  # the point of the test: anything else is a reader bug
        return True, f"{type(exc).__name__}: {exc}"[:300]
    return False, None


@pytest.mark.parametrize("name", list(FIXTURES))
def test_mutated_files_raise_only_regbench_errors(tmp_path: Path, name: str) -> None:
    suffix, data, tokens, is_mesh = FIXTURES[name]
    valid = tmp_path / f"valid{suffix}"
    valid.write_bytes(data)
    assert len(read_cloud(valid)) == 4  # the fixture itself is readable
    readers: list[Callable[[Path], object]] = [read_cloud] + ([read_mesh] if is_mesh else [])
    rng = np.random.default_rng(1000 + list(FIXTURES).index(name))  # one fixed seed per format
    failures, rejected = [], 0
    path = tmp_path / f"case{suffix}"
    for case in range(CASES_PER_FORMAT):
        path.write_bytes(_mutate(data, tokens, rng))
        for read in readers:
            was_rejected, problem = _outcome(read, path)
            rejected += was_rejected and read is read_cloud
            if problem is not None:
                failures.append(f"case {case} ({read.__name__}): {problem}")
    assert not failures, "\n".join(failures[:10])
    # The mutations must reach the checks: most cases are defects a reader rejects.
    assert rejected > CASES_PER_FORMAT // 4, rejected


def _huge_ply(path: Path, fmt: str = "binary_little_endian") -> Path:
    path.write_bytes(
        f"ply\nformat {fmt} 1.0\nelement vertex {10**20}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n".encode()
        + bytes(12)
    )
    return path


@pytest.mark.parametrize("fmt", ["binary_little_endian", "ascii"])
def test_a_ply_declaring_1e20_vertices_is_rejected_without_allocating(tmp_path: Path, fmt: str) -> None:
    path = _huge_ply(tmp_path / "huge.ply", fmt)
    tracemalloc.start()
    start = time.perf_counter()
    with pytest.raises(
        PairLoadError, match=r"huge\.ply: truncated: the header declares 100000000000000000000"
    ):
        read_cloud(path)
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert elapsed < 0.5 and peak < 1 << 20, (elapsed, peak)


def test_a_huge_ply_pair_in_a_pair_list_is_a_load_error_naming_the_file(tmp_path: Path) -> None:
    _huge_ply(tmp_path / "huge.ply")
    (tmp_path / "ok.xyz").write_bytes(_xyz())
    (tmp_path / "pairs.csv").write_text("source,target\nhuge.ply,ok.xyz\nok.xyz,ok.xyz\n")
    ds = FilesDataset(tmp_path / "pairs.csv")
    bad, good = ds.pair_ids()
    with pytest.raises(PairLoadError, match=r"pairs\.csv row 1 .*huge\.ply: truncated") as exc:
        ds.load(bad)
    assert exc.value.path == str(tmp_path / "huge.ply")
    assert len(ds.load(good).source) == 4  # the other pair still loads


@pytest.mark.parametrize(
    "header,match",
    [
        ("element vertex -4", "PLY header line 4: .-4. is not a count"),
        ("element vertex 4x", "'4x' is not a count"),
        ("element vertex " + "9" * 5000, "is not a count"),
    ],
)
def test_negative_or_malformed_ply_counts_are_errors(tmp_path: Path, header: str, match: str) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(_ply("ascii").replace(b"element vertex 4", header.encode()))
    with pytest.raises(PairLoadError, match=match):
        read_cloud(path)


@pytest.mark.parametrize(
    "old,new,match",
    [
        (b"POINTS 4", b"POINTS 5", r"POINTS 5 is not WIDTH × HEIGHT"),
        (b"POINTS 4", b"POINTS -4", r"'-4' is not a count"),
        (b"WIDTH 4", b"WIDTH 1" + b"0" * 40, r"is not a count"),
        (b"COUNT 1 1 1 1", b"COUNT 1 1 1 0", r"a COUNT is 0"),
        (b"TYPE F F F F", b"TYPE F F F FI", r"unsupported TYPE FI"),
        (b"DATA binary", b"DATA binary_compressed", r"binary_compressed' is not supported"),
    ],
)
def test_inconsistent_pcd_headers_are_errors(tmp_path: Path, old: bytes, new: bytes, match: str) -> None:
    path = tmp_path / "bad.pcd"
    path.write_bytes(_pcd("binary").replace(old, new))
    with pytest.raises(PairLoadError, match=match):
        read_cloud(path)


def test_a_pcd_declaring_many_points_is_rejected_before_reading(tmp_path: Path) -> None:
    path = tmp_path / "many.pcd"
    n = 10**15
    path.write_bytes(
        _pcd("binary").replace(b"WIDTH 4", f"WIDTH {n}".encode()).replace(b"POINTS 4", f"POINTS {n}".encode())
    )
    with pytest.raises(PairLoadError, match=rf"many\.pcd: truncated: the header declares {n} PCD points"):
        read_cloud(path)


class _Touch:
    """Unpickling this creates ``path``: the marker that a reader ran a pickle."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[object, tuple[Path]]:
        return (Path.touch, (self.path,))


def _npy_with_header(path: Path, header: dict, body: bytes) -> Path:
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(body)
    return path


def test_npy_pickles_are_never_loaded(tmp_path: Path) -> None:
    marker = tmp_path / "pickle-ran"
    path = tmp_path / "obj.npy"
    np.save(path, np.array([_Touch(marker)], dtype=object), allow_pickle=True)
    assert pickle.loads(pickle.dumps(_Touch(marker))) is None and marker.exists()  # the payload works…
    marker.unlink()
    with pytest.raises(PairLoadError, match=r"obj\.npy: holds object values"):
        read_cloud(path)
    assert not marker.exists()  # …but the reader never ran it


@pytest.mark.parametrize(
    "header,body,match",
    [
        ({"descr": "<f8", "fortran_order": False, "shape": (10**20, 3)}, bytes(96), "truncated: the header"),
        ({"descr": "<f8", "fortran_order": False, "shape": (4, 4)}, bytes(128), r"has shape \(4, 4\)"),
        ({"descr": "<f8", "fortran_order": False, "shape": (12,)}, bytes(96), r"has shape \(12,\)"),
        ({"descr": [("x", "<f8"), ("y", "<f8")], "fortran_order": False, "shape": (4,)}, bytes(64), "plain"),
        ({"descr": "<U3", "fortran_order": False, "shape": (4, 3)}, bytes(144), "expected a numeric array"),
    ],
)
def test_npy_headers_are_checked(tmp_path: Path, header: dict, body: bytes, match: str) -> None:
    path = _npy_with_header(tmp_path / "a.npy", header, body)
    with pytest.raises(PairLoadError, match=match):
        read_cloud(path)


def test_fortran_order_npy_reads_the_same_points(tmp_path: Path) -> None:
    path = tmp_path / "f.npy"
    np.save(path, np.asfortranarray(_POINTS * 2.0))
    assert np.array_equal(read_cloud(path).points, _POINTS * 2.0)


def test_ply_faces_with_negative_list_lengths_are_errors(tmp_path: Path) -> None:
    path = tmp_path / "neg.ply"
    data = _ply("binary_little_endian").replace(b"property list uchar int", b"property list char int")
    faces_at = data.index(b"end_header\n") + len(b"end_header\n") + 4 * 27
    path.write_bytes(data[:faces_at] + struct.pack("<b3i", -3, 0, 1, 2) + data[faces_at + 13 :])
    with pytest.raises(PairLoadError, match=r"neg\.ply: face 0 of 4: a list has the negative length -3"):
        read_mesh(path)


def _long_headers() -> dict[str, bytes]:
    """Headers past the readers' 1 MiB limit, each otherwise valid: one long comment, many lines."""
    from regbench.datasets.io.common import MAX_HEADER_BYTES

    body = b"0 0 0\n"
    ply = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
    pcd = b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\n"
    return {
        "ply-long-comment": ply + b"comment " + b"x" * MAX_HEADER_BYTES + b"\nend_header\n" + body,
        "ply-many-lines": ply + b"comment x\n" * (MAX_HEADER_BYTES // 10 + 1) + b"end_header\n" + body,
        "pcd-long-comment": b"# " + b"x" * MAX_HEADER_BYTES + b"\n" + pcd + b"DATA ascii\n" + body,
        "pcd-many-lines": b"# x\n" * 300 + pcd + b"DATA ascii\n" + body,
    }


@pytest.mark.parametrize("case", list(_long_headers()))
def test_a_header_past_the_readers_limit_says_so_naming_the_file(tmp_path: Path, case: str) -> None:
    """A 300 MB PLY header read "has no end_header": the header has one, past what the reader reads."""
    path = tmp_path / f"{case}.{case[:3]}"
    path.write_bytes(_long_headers()[case])
    with pytest.raises(PairLoadError) as caught:
        read_cloud(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    assert "truncated" not in message, message
    what = case[:3].upper()
    limit = "1048576 bytes" if "comment" in case or what == "PLY" else "200 lines"
    assert f"{what} header" in message and "this reader's limit" in message and limit in message, message


@pytest.mark.parametrize("suffix", ["ply", "pcd"])
def test_a_header_cut_short_still_reads_as_truncated(tmp_path: Path, suffix: str) -> None:
    """Under the limit, a missing end marker is what it was: truncated, or not that format."""
    head = b"ply\nformat ascii 1.0\nelement vertex 1\n" if suffix == "ply" else b"VERSION .7\nFIELDS x y z\n"
    path = tmp_path / f"cut.{suffix}"
    path.write_bytes(head)
    with pytest.raises(PairLoadError, match=r"truncated or not a (PLY|PCD) file"):
        read_cloud(path)
