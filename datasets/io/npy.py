"""NumPy ``.npy`` arrays read without trusting their header: never pickles, never a declared shape that
the file's bytes do not hold."""

from __future__ import annotations

import math
from pathlib import Path
from typing import BinaryIO

import numpy as np

from regbench.datasets.io.common import Columns, check_fits, fail, file_size

#: Dtype kinds a numeric array may have (bool, signed and unsigned integers, floats).
NUMERIC_KINDS = "biuf"


def read_npy_array(path: Path, *, kinds: str = NUMERIC_KINDS) -> np.ndarray:
    """A plain numeric array from a ``.npy`` file (any order; object dtypes and pickles are refused).

    The header's shape and dtype are checked against the file size before the data is read, so a file
    declaring a 10²⁰-element shape is rejected at once.

    Raises:
        PairLoadError: naming the file, for a missing or unreadable file, a bad header, a non-numeric or
            structured dtype (``kinds`` lists the accepted dtype kinds), or too few data bytes.
    """
    size = file_size(path)
    try:
        with open(path, "rb") as fh:
            shape, fortran, dtype = _header(path, fh)
            if dtype.hasobject or dtype.names is not None or dtype.subdtype is not None:
                raise fail(path, f"holds {dtype} values, expected a plain numeric array (no objects)")
            if dtype.kind not in kinds:
                raise fail(path, f"holds {dtype} values, expected a numeric array")
            if any(d < 0 for d in shape):
                raise fail(path, f"declares the negative shape {shape}")
            count = math.prod(shape)
            check_fits(path, count, dtype.itemsize, size - fh.tell(), "array values")
            data = np.frombuffer(fh.read(count * dtype.itemsize), dtype=dtype, count=count)
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror or exc})") from exc
    return data.reshape(shape, order="F" if fortran else "C")


def _header(path: Path, fh: BinaryIO) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran order, dtype) from the header; numpy parses it as a Python literal, no pickle."""
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            return np.lib.format.read_array_header_1_0(fh)
        if version in ((2, 0), (3, 0)):
            return np.lib.format.read_array_header_2_0(fh)
    except (
        Exception
    ) as exc:  # numpy's parser of untrusted text: any failure (ValueError, TokenError…) is ours
        raise fail(path, f"not a readable .npy array ({type(exc).__name__}: {exc})") from None
    raise fail(path, f"not a readable .npy array (unsupported format version {version})")


def read_npy_cloud(path: Path) -> Columns:
    """(N,3) xyz or (N,6) xyz + normals, any real numeric dtype."""
    arr = read_npy_array(path, kinds="iuf")
    if arr.ndim == 1 and arr.size == 0:
        raise fail(path, "the cloud is empty")
    if arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise fail(path, f"has shape {arr.shape}, expected (N, 3) or (N, 6) = xyz + normals")
    arr = arr.astype(np.float64)
    return Columns(arr[:, :3], arr[:, 3:] if arr.shape[1] == 6 else None)
