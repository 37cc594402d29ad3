"""What a contextual preprocessing stage gets besides its cloud (:class:`StageContext`).

A leaf below :mod:`regbench.harness.spec.preprocess` and the stages it registers (e.g.
:mod:`regbench.harness.spec.gsfilter_stage`), so a stage module never imports the pipeline that calls it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StageContext:
    """What a contextual stage (``StageDef.contextual``) gets besides its cloud: the side it cleans, the
    pair's camera centres on that side ((C,3) or None) and a random stream of its own."""

    side: str
    cameras: np.ndarray | None
    rng: np.random.Generator
