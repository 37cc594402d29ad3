"""Where the real test data lives: one place computes it, ``REGBENCH_SHARED_DATA`` overrides it.

The data (point clouds, RGB-D frames, SfM models, checkpoints; docs/data-sources.md) sits beside the
repository as ``../shared/data`` and is never committed. Tests reach it through :func:`shared`, which skips
the calling test with the missing path when the folder or the file is absent. Test modules import it as
``from ..conftest import shared`` (pytest's importlib mode names this module ``tests.conftest``).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

#: The shared data folder: $REGBENCH_SHARED_DATA, else ``../shared/data`` beside the repository.
SHARED_DATA = Path(
    os.environ.get("REGBENCH_SHARED_DATA") or Path(__file__).resolve().parents[1].parent / "shared" / "data"
)


def shared(rel: str | Path = "") -> Path:
    """``SHARED_DATA / rel``, or skip the calling test when it does not exist (the reason names the path)."""
    path = SHARED_DATA / rel
    if not path.exists():
        pytest.skip(
            f"shared data not present: {path} (set REGBENCH_SHARED_DATA to the folder, or check out "
            "../shared/data beside the repository)"
        )
    return path
