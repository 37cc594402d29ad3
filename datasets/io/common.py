"""What the point-cloud readers share: the error they raise, bounded file reads, text tables, colours.

Every failure is a :class:`~regbench.errors.PairLoadError` with ``path`` set, so the runner can record the
pair as skipped and say which file was at fault. Clouds with NaN/inf points or no points at all are
rejected, never cleaned silently: a benchmark must not quietly change its inputs.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from regbench.errors import InvalidInputError, PairLoadError
from regbench.types import PointCloud

#: The longest header a reader scans for its end (PLY ``end_header``, PCD ``DATA``); real ones are < 4 KiB.
MAX_HEADER_BYTES = 1 << 20
#: Decimal digits a header count may have: larger counts cannot be real, and need no big-int parsing.
_MAX_COUNT_DIGITS = 30
_COUNT = re.compile(r"[0-9]+")


@dataclass
class Columns:
    """What a format reader extracts: (N,3) points in file units, optional (N,3) normals, colours in [0,1],
    and per-point attributes (name → (N,) or (N,k); ``length_attributes`` name those in file units)."""

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    attributes: dict[str, np.ndarray] = field(default_factory=dict)
    length_attributes: tuple[str, ...] = ()


def fail(path: Path, message: str) -> PairLoadError:
    """The error every reader raises: ``"<path>: <message>"`` with ``path`` set."""
    return PairLoadError(f"{path}: {message}", path=str(path))


def read_bytes(path: Path) -> bytes:
    """The whole file; an OSError becomes a PairLoadError naming it."""
    try:
        return path.read_bytes()
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror or exc})") from exc


def file_size(path: Path) -> int:
    """The file's size in bytes; an OSError becomes a PairLoadError naming it."""
    try:
        return path.stat().st_size
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror or exc})") from exc


def read_header(path: Path, marker: bytes, what: str) -> bytes:
    """The file's bytes up to and including the line holding ``marker`` (at most :data:`MAX_HEADER_BYTES`).

    Reads in small chunks, so a large file is not read whole just to look at its header.
    """
    head = b""
    try:
        with open(path, "rb") as fh:
            while len(head) < MAX_HEADER_BYTES:
                chunk = fh.read(1 << 14)
                head += chunk
                at = head.find(marker)
                if at >= 0:
                    end = head.find(b"\n", at)
                    if end >= 0:
                        return head[: end + 1]
                    if not chunk:  # the marker ends the file
                        return head
                if not chunk:
                    break
    except OSError as exc:
        raise fail(path, f"cannot be read ({exc.strerror or exc})") from exc
    marker_text = marker.decode().strip()
    if len(head) >= MAX_HEADER_BYTES:  # stopped at the limit, not at the end of the file
        raise fail(path, header_too_long(what, f"no {marker_text!r} line in its first"))
    raise fail(path, f"{what} header has no {marker_text!r} line (truncated or not a {what} file)")


def header_too_long(what: str, found: str) -> str:
    """The message for a header past :data:`MAX_HEADER_BYTES`: what the reader found, and its limit."""
    return (
        f"{what} header is larger than this reader's limit of {MAX_HEADER_BYTES} bytes ({found} "
        f"{MAX_HEADER_BYTES >> 20} MiB; real headers are under 4 KiB): not a {what} file this reader takes"
    )


def parse_count(path: Path, text: str, where: str) -> int:
    """A non-negative decimal count from a header; anything else (sign, letters, 10³⁰ and more) raises."""
    if not _COUNT.fullmatch(text) or len(text.lstrip("0")) > _MAX_COUNT_DIGITS:
        raise fail(path, f"{where}: {text!r} is not a count (a non-negative integer below 10^30)")
    return int(text)


def check_fits(path: Path, count: int, bytes_each: int, available: int, what: str) -> None:
    """Raise unless ``count`` items of at least ``bytes_each`` bytes fit in the ``available`` bytes.

    Called before any allocation, so a header that declares 10²⁰ points costs nothing.
    """
    need = count * bytes_each  # Python ints: no overflow
    if need > available:
        raise fail(
            path,
            f"truncated: the header declares {count} {what} (≥ {need} bytes), the file holds {available}",
        )


_SPLIT = re.compile(r"[,\s]+")


def numeric_lines(path: Path) -> list[tuple[int, list[str]]]:
    """Non-empty, non-comment lines as (1-based line number, tokens split on whitespace or commas)."""
    text = read_bytes(path).decode("utf-8", errors="replace")
    out = []
    for line_no, line in enumerate(text.splitlines(), start=1):
        stripped = line.split("#", 1)[0].strip()
        if stripped:
            out.append((line_no, _SPLIT.split(stripped.strip(","))))
    return out


def floats(path: Path, line_no: int, tokens: list[str]) -> list[float]:
    """The tokens as floats; the first that is not a number is named with its line."""
    try:
        return [float(t) for t in tokens]
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise fail(path, f"line {line_no}: {bad!r} is not a number") from None


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def text_table(path: Path, lines: list[str], line_numbers: Sequence[int], columns: int) -> np.ndarray:
    """Parse text rows of exactly ``columns`` numbers into (len(lines), columns) float64.

    ``line_numbers[k]`` is the file line number of ``lines[k]`` (for messages).
    """
    tokens = " ".join(lines).split()
    if len(tokens) != len(lines) * columns:
        for line_no, line in zip(line_numbers, lines, strict=True):
            found = len(line.split())
            if found != columns:
                raise fail(path, f"line {line_no}: has {found} values, expected {columns}")
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        for line_no, line in zip(line_numbers, lines, strict=True):
            floats(path, line_no, line.split())
        # Python's float() accepts a few spellings numpy does not (e.g. "1_0"); still not a number here.
        raise fail(path, "holds a value that is not a plain decimal number") from None
    return values.reshape(len(lines), columns)


def colors_from_channels(r: np.ndarray, g: np.ndarray, b: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """(N,3) colours in [0,1]: integer channels are divided by their type's maximum (uchar → /255)."""
    rgb = np.stack([r, g, b], axis=1).astype(np.float64)
    if dtype.kind in "iu":
        rgb /= float(np.iinfo(dtype).max)
    return rgb


def colors_from_packed(packed: np.ndarray) -> np.ndarray:
    """(N,3) colours in [0,1] from uint32 values 0x00RRGGBB (PCL's packed rgb)."""
    packed = packed.astype(np.uint32)
    rgb = np.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF], axis=1)
    return rgb.astype(np.float64) / 255.0


def to_cloud(path: Path, cols: Columns, unit_scale: float) -> PointCloud:
    """Check the columns (non-empty, finite) and build the cloud in metres."""
    points = np.asarray(cols.points, dtype=np.float64)
    if len(points) == 0:
        raise fail(path, "the cloud is empty")
    bad = int(np.count_nonzero(~np.isfinite(points).all(axis=1)))
    if bad:
        raise fail(path, f"{bad} of {len(points)} points have NaN or infinite coordinates")
    if cols.normals is not None:
        bad = int(np.count_nonzero(~np.isfinite(cols.normals).all(axis=1)))
        if bad:
            raise fail(path, f"{bad} of {len(points)} normals have NaN or infinite values")
    attributes = {k: v * unit_scale if k in cols.length_attributes else v for k, v in cols.attributes.items()}
    try:
        return PointCloud(points * unit_scale, cols.normals, cols.colors, attributes=attributes)
    except InvalidInputError as exc:
        raise fail(path, exc.message) from exc
