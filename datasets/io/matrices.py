"""4×4 matrices (text or ``.npy``), Redwood/3DMatch ``.log``/``.info`` blocks, and rigidity checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from regbench.datasets.io.common import fail, floats, numeric_lines
from regbench.datasets.io.npy import read_npy_array
from regbench.errors import PairLoadError
from regbench.geometry import nearest_rotation, rigid_defect

__all__ = ["GT_ROUNDING_TOL", "read_info", "read_log", "read_matrix", "rigid_transform"]

#: Tolerance on max|RᵀR − I| under which a rotation block is re-orthonormalised instead of rejected. Real
#: ground truth is not orthonormal to the core's 1e-6: every 3DMatch redkitchen gt.log block misses it
#: (median 1.2e-4, worst 5.1e-4); Open3D's init.log misses it by 1e-5. Scale or shear errors are far larger.
GT_ROUNDING_TOL = 2e-3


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
    for line_no, tokens in numeric_lines(path):
        values.extend(floats(path, line_no, tokens))
    if len(values) != 16:
        raise fail(path, f"holds {len(values)} numbers, expected 16 (a 4×4 matrix)")
    return np.array(values, dtype=np.float64).reshape(4, 4)


def _read_npy_matrix(path: Path) -> np.ndarray:
    if not path.is_file():
        raise fail(path, "no such file")
    arr = read_npy_array(path, kinds="iuf")
    if arr.size != 16:
        raise fail(path, f"holds {arr.shape} values, expected a 4×4 numeric matrix")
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


def _read_blocks(path: Path, rows: int) -> list[tuple[int, int, int, np.ndarray]]:
    """Blocks of a header line ``i j n`` followed by ``rows`` lines of ``rows`` numbers."""
    lines = numeric_lines(path)
    blocks = []
    k = 0
    while k < len(lines):
        line_no, tokens = lines[k]
        header = floats(path, line_no, tokens)
        if len(header) != 3 or not all(np.isfinite(v) and v == int(v) for v in header):
            raise fail(path, f"line {line_no}: expected a block header 'i j n' (3 integers), found {tokens}")
        if k + rows >= len(lines):
            raise fail(path, f"line {line_no}: the block ends early (expected {rows} matrix rows after it)")
        matrix = []
        for row_no, row_tokens in lines[k + 1 : k + 1 + rows]:
            values = floats(path, row_no, row_tokens)
            if len(values) != rows:
                raise fail(path, f"line {row_no}: expected {rows} numbers, found {len(values)}")
            matrix.append(values)
        i, j, n = (int(v) for v in header)
        blocks.append((i, j, n, np.array(matrix, dtype=np.float64)))
        k += 1 + rows
    return blocks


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
