"""Point clouds from files: :func:`read_cloud` dispatches on the suffix to the per-format readers.

Formats: PLY (ascii, binary_little_endian, binary_big_endian), PCD (ascii, binary), whitespace text
(``.xyz``/``.txt``/``.pts``) and NumPy ``.npy``. Every failure raises
:class:`~regbench.errors.PairLoadError` with ``path`` set (see :mod:`regbench.datasets.io.common`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from regbench.datasets.io.common import Columns, fail, to_cloud
from regbench.datasets.io.npy import read_npy_cloud
from regbench.datasets.io.pcd import read_pcd_cloud
from regbench.datasets.io.ply import read_ply_cloud
from regbench.datasets.io.text import read_text_cloud
from regbench.errors import InvalidInputError
from regbench.types import PointCloud

__all__ = ["CLOUD_SUFFIXES", "read_cloud"]

_READERS: dict[str, Callable[[Path], Columns]] = {
    ".ply": read_ply_cloud,
    ".pcd": read_pcd_cloud,
    ".xyz": read_text_cloud,
    ".txt": read_text_cloud,
    ".pts": read_text_cloud,
    ".npy": read_npy_cloud,
}

#: Suffixes :func:`read_cloud` understands (lower case, with the dot).
CLOUD_SUFFIXES: tuple[str, ...] = tuple(_READERS)


def read_cloud(path: Path | str, *, unit_scale: float = 1.0) -> PointCloud:
    """Read a point cloud, dispatching on the suffix.

    Args:
        path: a ``.ply``, ``.pcd``, ``.xyz``, ``.txt``, ``.pts`` or ``.npy`` file.
        unit_scale: metres per file unit; points are multiplied by it (normals and colours are not).

    Returns:
        A :class:`PointCloud`: (N,3) float64 points in metres, plus normals/colours when the file has them.

    Raises:
        PairLoadError: naming the file, for a missing file, unknown suffix, bad header, header counts the
            file cannot hold, truncated or corrupt data, wrong column count, NaN/inf points or an empty cloud.
    """
    path = Path(path)
    if not (np.isfinite(unit_scale) and unit_scale > 0):
        raise InvalidInputError(f"unit_scale: must be a finite positive number, got {unit_scale}")
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        known = ", ".join(sorted(_READERS))
        raise fail(path, f"unknown point-cloud format {path.suffix!r} (known: {known})")
    if not path.is_file():
        raise fail(path, "no such file")
    return to_cloud(path, reader(path), unit_scale)
