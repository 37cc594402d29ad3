"""Whitespace (or comma) separated point columns: ``.xyz``, ``.txt`` and ``.pts`` files."""

from __future__ import annotations

from pathlib import Path

from regbench.datasets.io.common import Columns, fail, read_bytes, text_table


def read_text_cloud(path: Path) -> Columns:
    """Columns ``x y z`` or ``x y z nx ny nz``; ``#``/``//`` comments skipped.

    A ``.pts`` file may start with a line holding only the point count, which is skipped.
    """
    text = read_bytes(path).decode("utf-8", errors="replace")
    numbered = [
        (k, line.strip().replace(",", " "))
        for k, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith(("#", "//"))
    ]
    first = numbered[0][1] if numbered else ""
    if path.suffix.lower() == ".pts" and first.isascii() and first.isdigit():
        numbered = numbered[1:]
    if not numbered:
        raise fail(path, "the cloud is empty")
    line_numbers = [k for k, _ in numbered]
    lines = [line for _, line in numbered]
    columns = len(lines[0].split())
    if columns not in (3, 6):
        expected = "expected 3 (x y z) or 6 (x y z nx ny nz)"
        raise fail(path, f"line {line_numbers[0]}: has {columns} columns, {expected}")
    values = text_table(path, lines, line_numbers, columns)
    return Columns(values[:, :3], values[:, 3:6] if columns == 6 else None)
