"""``A+B`` chains: each step refines from the previous step's estimate (e.g. ``fgr+icp``)."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from regbench.registrar import Registrar, RegistrarInfo
from regbench.types import PointCloud, Result


class Chain(Registrar):
    """Runs registrars in order; step k starts from step k−1's estimate, step 0 from the pair's init.

    Its kind, ``needs_init`` and ``needs_normals`` follow the first step (a global first step makes the
    chain global); it is deterministic only when every step is, and runs only where every step can.
    """

    name = "chain"

    def __init__(self, *, steps: Sequence[tuple[str, Registrar]]) -> None:
        self.steps = list(steps)
        first = self.steps[0][1].info
        devices = set(first.devices)
        for _, step in self.steps[1:]:
            devices &= set(step.info.devices)
        self._info = RegistrarInfo(
            kind=first.kind,
            needs_init=first.needs_init,
            needs_normals=any(s.info.needs_normals for _, s in self.steps),
            uses_colors=any(s.info.uses_colors for _, s in self.steps),
            needs_rgbd=any(s.info.needs_rgbd for _, s in self.steps),
            deterministic=all(s.info.deterministic for _, s in self.steps),
            devices=tuple(sorted(devices)) or ("cpu",),
        )

    @property
    def info(self) -> RegistrarInfo:  # type: ignore[override]
        return self._info

    def get_params(self) -> dict[str, Any]:
        """Params per step, keyed ``"<position>:<label>"`` so that ``icp+icp`` keeps both."""
        return {f"{k}:{label}": step.get_params() for k, (label, step) in enumerate(self.steps)}

    def check_params(self) -> None:
        for _, step in self.steps:
            step.check_params()

    def setup(self, device: str = "cpu") -> None:
        for _, step in self.steps:
            step.setup(device)

    def register(
        self, source: PointCloud, target: PointCloud, *, init: np.ndarray, rng: np.random.Generator
    ) -> Result:
        T = np.array(init, dtype=np.float64)
        diagnostics: dict[str, Any] = {}
        stage_times: dict[str, float] = {}
        iterations = 0
        converged = True
        for k, (label, step) in enumerate(self.steps):
            t0 = time.perf_counter()
            result = step.register(source, target, init=T, rng=rng)
            stage_times[f"{k}:{label}"] = time.perf_counter() - t0
            T = np.array(result.T, dtype=np.float64)
            converged = converged and result.converged
            iterations += result.iterations or 0
            diagnostics.update({f"{k}:{label}.{key}": value for key, value in result.diagnostics.items()})
        return Result(
            T=T,
            converged=converged,
            iterations=iterations or None,
            diagnostics=diagnostics,
            stage_times=stage_times,
        )
