"""The ``synthetic`` dataset: procedural shapes sampled twice, with no downloads.

Pair ``i`` draws a shape of family ``families[i % len(families)]`` (see :mod:`regbench.datasets.gen.families`)
from ``SeedSequence(seed, spawn_key=(i,))`` and samples its surface twice, independently, into the source
and the target (``points`` points each, with normals). Source and target share one frame, so the ground
truth is the identity: the misalignment, noise and cropping come from the run's perturbations. Because
each pair has its own seed, pair ``i`` is the same whatever ``pairs`` is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from numbers import Real
from typing import Any, ClassVar

import numpy as np

from regbench.dataset import Dataset, Modality, hash_generator
from regbench.datasets.gen.families import FAMILIES, make_shape
from regbench.datasets.gen.primitives import Shape
from regbench.datasets.options import integer_option, pairs_option
from regbench.errors import ConfigError, PairLoadError
from regbench.types import Pair, PointCloud

DEFAULT_PAIRS = 24
DEFAULT_POINTS = 5000
#: Most points per cloud: generating a pair takes about 230 bytes per point (measured at 400000 points).
MAX_POINTS = 5_000_000
_WHY_POINTS = "generating a pair takes about 230 bytes per point: some 1.1 GiB at the limit"


def _int_option(name: str, value: object, minimum: int) -> int:
    return integer_option("synthetic", name, value, minimum)


def _size_option(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"synthetic: size must be a finite length > 0 in metres, got {value!r}")
    return float(value)


def _families_option(value: str | Sequence[str]) -> tuple[str, ...]:
    """Parse ``"a,b"`` or ``["a", "b"]`` into known family names, in order (repeats allowed)."""
    items = (
        value.split(",")
        if isinstance(value, str)
        else list(value)
        if isinstance(value, Sequence)
        else [value]
    )
    if not all(isinstance(f, str) for f in items):
        raise ConfigError(
            f"synthetic: families must be names, got {value!r}", hint=f"known: {', '.join(FAMILIES)}"
        )
    names = tuple(f.strip() for f in items if f.strip())
    if not names:
        raise ConfigError("synthetic: families is empty", hint=f"known: {', '.join(FAMILIES)}")
    for name in names:
        if name not in FAMILIES:
            raise ConfigError(f"synthetic: unknown shape family {name!r}; known: {', '.join(FAMILIES)}")
    return names


class SyntheticDataset(Dataset):
    """Pairs of independent samplings of procedural shapes; ground truth identity.

    Options:
        pairs: number of pairs (default 24).
        points: points per cloud (default 5000).
        seed: generator seed (≥ 0).
        families: comma-separated names or a sequence, cycled over the pairs.
        size: approximate largest extent of every shape in metres.
    """

    name: ClassVar[str] = "synthetic"
    modality: ClassVar[Modality] = "synthetic"
    version: ClassVar[str] = "1"
    samples_points: ClassVar[bool] = True
    default_success: ClassVar[str] = "synthetic"
    default_perturbation: ClassVar[str] = "rotate=0..20,translate=0..0.05,noise=0.002"

    def __init__(
        self,
        *,
        pairs: int | None = None,
        points: int | None = None,
        seed: int = 0,
        families: str | Sequence[str] = "primitives,furniture,rubble",
        size: float = 1.0,
    ) -> None:
        n_pairs = pairs_option("synthetic", DEFAULT_PAIRS if pairs is None else pairs)
        self.n_points = integer_option(
            "synthetic",
            "points",
            DEFAULT_POINTS if points is None else points,
            1,
            at_most=MAX_POINTS,
            why=_WHY_POINTS,
        )
        seed = _int_option("seed", seed, 0)  # SeedSequence takes non-negative entropy only
        super().__init__(pairs=n_pairs, points=self.n_points, seed=seed)
        self.families = _families_option(families)
        self.size = _size_option(size)
        self._ids = tuple(f"{i:04d}-{self.family(i)}" for i in range(n_pairs))
        self._index = {pid: i for i, pid in enumerate(self._ids)}

    def family(self, index: int) -> str:
        """The shape family of pair ``index`` (0-based)."""
        return self.families[index % len(self.families)]

    def shape(self, index: int) -> Shape:
        """The shape of pair ``index``, drawn from ``SeedSequence(seed, spawn_key=(index,))``."""
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(index,)))
        return make_shape(self.family(index), rng, size=self.size)

    def pair_ids(self) -> Sequence[str]:
        return self._ids

    def load(self, pair_id: str) -> Pair:
        """Generate pair ``pair_id`` (``"0007-rubble"``); PairLoadError for an id this dataset lacks."""
        index = self._index.get(pair_id)
        if index is None:
            last = self._ids[-1]
            raise PairLoadError(
                f"synthetic: unknown pair id {pair_id!r}; ids run {self._ids[0]!r} … {last!r}",
                field="pair_id",
            )
        shape = self.shape(index)
        # The two samplings have their own streams (children of the pair's seed), so the shape does not
        # depend on ``points`` and the source does not depend on the target.
        source = self._sample(shape, index, 0)
        target = self._sample(shape, index, 1)
        meta = {"family": shape.family, "shape_index": index}
        return Pair(pair_id, source, target, T_gt=np.eye(4), T_init=np.eye(4), scale=None, meta=meta)

    def _sample(self, shape: Shape, index: int, which: int) -> PointCloud:
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(index, which)))
        points, normals = shape.sample(self.n_points, rng)
        return PointCloud(points, normals)

    def default_tau(self) -> float:
        """τ = 2 % of ``size`` at 5000 points, scaled with the point spacing (∝ 1/√points), in metres.

        About two mean sampling spacings: an exactly aligned pair with 2 mm noise then scores a hit rate
        near 0.98, where 1 % of the size would cap it near 0.65.
        """
        return 0.02 * self.size * math.sqrt(DEFAULT_POINTS / self.n_points)

    def input_hash(self) -> str:
        # ``pairs`` is left out: pair i is the same whatever the count, so its records stay comparable.
        return hash_generator(
            self.name,
            self.version,
            seed=self.seed,
            points=self.points,
            families=list(self.families),
            size=self.size,
        )

    def options(self) -> dict[str, Any]:
        return {
            "pairs": self.pairs,
            "points": self.points,
            "seed": self.seed,
            "families": ",".join(self.families),
            "size": self.size,
        }
