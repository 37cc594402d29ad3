"""The ``identity`` baseline: returns the initial pose unchanged.

It is the floor of every results table (what doing nothing scores) and the harness's self-test.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from regbench.geometry import as_rigid_transform
from regbench.registrar import Registrar, RegistrarInfo, require_registrable
from regbench.types import PointCloud, Result


class Identity(Registrar):
    """Return ``init`` as the estimate (a copy; the inputs are only validated)."""

    name: ClassVar[str] = "identity"
    info: ClassVar[RegistrarInfo] = RegistrarInfo(kind="baseline", needs_init=True)

    def __init__(self) -> None:
        pass

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        """The 4×4 float64 transform target ← source equal to ``init``; ``rng`` is unused."""
        # Validate like every other registrar, so the baseline fails on exactly the pairs they fail on.
        require_registrable(source, "source")
        require_registrable(target, "target")
        T = as_rigid_transform(init, "init")  # np.array(...) inside: always a fresh copy
        return Result(T=T, converged=True, iterations=None)
