"""Bootstrap intervals for every row of a summary table at once (the ``<col>_lo`` / ``<col>_hi`` columns).

A summary has G groups (rows) and each group's records fall into its pairs (the clusters that the
bootstrap resamples; :mod:`regbench.harness.stats.bootstrap` says why pairs and not records). Group g is
resampled exactly as :func:`regbench.harness.stats.bootstrap.bootstrap_many` would resample it alone — its
own K_g pairs drawn with replacement, from its own seeded stream — but all groups and all statistics are
evaluated together, vectorised over resamples, groups and records:

- a **mean** (success rates are means of 0/1 values) is a ratio of two weighted sums over the group's
  pairs (the pairs' value sums and counts), one matrix product per group for every column at once;
- a **median** sorts each column's records once by (group, value); a resample's median is where the
  running sum of its weights, in that order, crosses half the group's total, found by one binary search
  per resample for all groups; only a window around each group's middle is summed (the weight before
  the window is one more linear sum), and a crossing outside it is recomputed over the whole group;
- BCa's leave-one-pair-out jackknife is closed form for both: a mean subtracts the pair's sums, and a
  median finds the order statistics that remain once the pair's few records are taken out.

Group g's stream is seeded from (the run's seed, a hash of g's key values), so a row's interval does
not depend on which other rows the table holds, and equals a direct
:func:`regbench.harness.stats.bootstrap.interval` call on that row's records with :func:`group_seed`.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from regbench.errors import ConfigError
from regbench.harness.stats import bootstrap as bs

Kind = Literal["mean", "median"]
#: Resamples per group. Measured on 24 pairs × 3 repeats, 30 seeds: the bounds of 1000 resamples vary
#: between seeds by 1–4% of the interval's width (success, median and mean of a skewed error).
DEFAULT_RESAMPLES = 1000
DEFAULT_METHOD = "bca"
#: (resamples × clusters) or (resamples × records) cells evaluated at a time, bounding memory (~100 MB).
_CELLS = 4_000_000
#: Groups evaluated together: at most this many clusters (and groups) per batch.
_BATCH_CLUSTERS = 20_000
_BATCH_GROUPS = 256
#: A median's window: this many standard deviations of its crossing's position each way, plus records.
_WINDOW_SIGMAS = 8.0
_WINDOW_SLACK = 8


@dataclass(frozen=True)
class CiSpec:
    """How summary intervals are computed: two-sided ``level``, ``method`` (bca | percentile),
    ``resamples`` per group, and the ``seed`` (the run's)."""

    level: float = 0.95
    method: str = DEFAULT_METHOD
    resamples: int = DEFAULT_RESAMPLES
    seed: int = 0

    def describe(self) -> str:
        """E.g. ``95% BCa bootstrap over pairs (1000 resamples, seed 0)``."""
        name = "BCa" if self.method == "bca" else self.method
        runs = f"{self.resamples} resamples, seed {self.seed}"
        return f"{100 * self.level:g}% {name} bootstrap over pairs ({runs})"

    def to_dict(self) -> dict[str, Any]:
        return {"level": self.level, "method": self.method, "resamples": self.resamples, "seed": self.seed}


def ci_spec(
    level: float | None, method: str | None, *, seed: int, resamples: int = DEFAULT_RESAMPLES
) -> CiSpec | None:
    """The CiSpec of ``--ci LEVEL --ci-method METHOD`` (None for ``--ci 0``: no intervals); ConfigError
    for a level outside [0, 1) or an unknown method."""
    level = 0.95 if level is None else float(level)
    method = method or DEFAULT_METHOD
    if method not in bs.METHODS:
        raise ConfigError(f"--ci-method {method!r} is not an interval method", hint="bca or percentile")
    if level == 0:
        return None
    if not 0 < level < 1:
        raise ConfigError(
            f"--ci {level:g} is not a confidence level in (0, 1)", hint="e.g. 0.95, or 0 for none"
        )
    return CiSpec(level, method, int(resamples), int(seed))


def saved_ci(info: dict[str, Any], level: float | None, method: str | None) -> CiSpec | None:
    """The CiSpec for a run folder's summary: the flags where given, else what its run.json recorded
    (``ci``: its settings, or null for none), else the defaults; seeded with the run's seed."""
    if level is None and "ci" in info and info["ci"] is None:
        return None
    saved = info.get("ci") or {}
    return ci_spec(
        saved.get("level") if level is None else level,
        method or saved.get("method"),
        seed=int(info.get("seed") or 0),
        resamples=int(saved.get("resamples", DEFAULT_RESAMPLES)),
    )


def group_seed(seed: int, key: Sequence[object]) -> int:
    """The seed of one group's resamples: from the run's ``seed`` and the group's key values."""
    text = "\x1f".join(str(v) for v in key).encode()
    return int(np.random.SeedSequence([int(seed), zlib.crc32(text)]).generate_state(1)[0])


@dataclass(frozen=True)
class Bounds:
    """Per statistic (D,) and group (G,): ``lo``, ``hi`` (D, G) and the method each used (D, G)."""

    lo: np.ndarray
    hi: np.ndarray
    method: np.ndarray


def group_intervals(
    columns: Sequence[tuple[np.ndarray, Kind]],
    groups: np.ndarray,
    clusters: Sequence[object] | np.ndarray,
    keys: Sequence[Sequence[object]],
    ci: CiSpec,
) -> Bounds:
    """Intervals of D statistics for G groups: ``columns`` holds each statistic's record values (N,)
    (NaN where a record does not count) and kind; ``groups`` (N,) each record's group index in 0..G−1,
    ``clusters`` (N,) its pair label (resampled within its group), ``keys`` (G,) each group's key values
    (its seed). A group with fewer than 2 pairs, or whose statistic is undefined, gets NaN bounds."""
    n_groups, d = len(keys), len(columns)
    lo, hi = np.full((d, n_groups), np.nan), np.full((d, n_groups), np.nan)
    used = np.full((d, n_groups), ci.method, dtype=object)
    if n_groups == 0 or d == 0:
        return Bounds(lo, hi, used)
    groups = np.asarray(groups, dtype=np.intp)
    codes, sizes = _cluster_codes(groups, clusters, n_groups)
    values = np.column_stack([np.asarray(v, dtype=float) for v, _ in columns])  # (N, D)
    kinds = [k for _, k in columns]
    seeds = [group_seed(ci.seed, k) for k in keys]
    eligible = np.flatnonzero(sizes >= 2)
    with _one_blas_thread():
        for batch in _batches(eligible, sizes):
            _solve(batch, groups, codes, sizes, values, kinds, seeds, ci, (lo, hi, used))
    return Bounds(lo, hi, used)


def _one_blas_thread() -> Any:
    """The products here are small (2·D × K_g by K_g × r): one BLAS thread runs them fastest, and a
    pool of threads that spin while waiting slows them by an order of magnitude on a busy machine."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _solve(
    batch: np.ndarray,
    groups: np.ndarray,
    codes: np.ndarray,
    sizes: np.ndarray,
    values: np.ndarray,
    kinds: Sequence[Kind],
    seeds: Sequence[int],
    ci: CiSpec,
    out: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    """Fill ``out`` (lo, hi, method; each (D, G)) for the groups of one ``batch``."""
    n_groups = len(sizes)
    rows = np.flatnonzero(np.isin(groups, batch))
    local = np.full(n_groups, -1)
    local[batch] = np.arange(len(batch))
    starts = np.concatenate([[0], np.cumsum(sizes[batch])[:-1]])
    cluster = codes[rows] + starts[local[groups[rows]]]  # numbered group by group within the batch
    problem = _Batch(values[rows], kinds, local[groups[rows]], cluster, sizes[batch], starts)
    found = problem.intervals([seeds[g] for g in batch], ci)
    for target, part in zip(out, found, strict=True):
        target[:, batch] = part


def _cluster_codes(
    groups: np.ndarray, clusters: Sequence[object] | np.ndarray, n_groups: int
) -> tuple[np.ndarray, np.ndarray]:
    """Each record's cluster index within its group (numbered by first appearance, as
    :func:`regbench.harness.stats.bootstrap.cluster_codes` numbers them) and each group's cluster count
    K_g."""
    pair, _ = _factorize(clusters)
    combined = groups.astype(np.int64) * (int(pair.max(initial=0)) + 1) + pair
    _, first, inverse = np.unique(combined, return_index=True, return_inverse=True)
    owner = groups[first]
    order = np.lexsort((first, owner))  # clusters group by group, in order of first appearance
    rank = np.empty(len(order), dtype=np.intp)
    rank[order] = np.arange(len(order))
    sizes = np.bincount(owner, minlength=n_groups)
    within = rank - (np.cumsum(sizes) - sizes)[owner]
    return within[inverse.ravel()], sizes


def _factorize(labels: Sequence[object] | np.ndarray) -> tuple[np.ndarray, int]:
    import pandas as pd

    codes, uniques = pd.factorize(np.asarray(labels, dtype=object))
    return codes.astype(np.int64), len(uniques)


def _batches(eligible: np.ndarray, sizes: np.ndarray) -> list[np.ndarray]:
    """Consecutive runs of the eligible groups, each with at most ``_BATCH_CLUSTERS`` clusters (or one
    group) and ``_BATCH_GROUPS`` groups: what one vectorised evaluation holds in memory."""
    out, current, held = [], [], 0
    for g in eligible:
        if current and (held + sizes[g] > _BATCH_CLUSTERS or len(current) >= _BATCH_GROUPS):
            out.append(np.array(current))
            current, held = [], 0
        current.append(g)
        held += int(sizes[g])
    if current:
        out.append(np.array(current))
    return out


class _Batch:
    """Records (n,) of G groups with C clusters numbered group by group (group g: ``starts[g]`` …
    ``starts[g] + sizes[g] − 1``), and D statistic columns (n, D)."""

    def __init__(
        self,
        values: np.ndarray,
        kinds: Sequence[Kind],
        group: np.ndarray,
        cluster: np.ndarray,
        sizes: np.ndarray,
        starts: np.ndarray,
    ) -> None:
        self.values, self.group, self.cluster = values, group, cluster
        self.sizes, self.starts = sizes, starts
        self.n_clusters = int(sizes.sum())
        self.owner = np.repeat(np.arange(len(sizes)), sizes)  # (C,) group of each cluster
        self.columns: list[_MeanColumn | _MedianColumn] = [
            _MeanColumn(values[:, j], self) if kind == "mean" else _MedianColumn(values[:, j], self)
            for j, kind in enumerate(kinds)
        ]
        # Every linear part of every column: a mean's cluster sums and counts, a median's records before
        # its window and its valid records. Each is a per-group product with the weights; identical
        # parts (many columns count the same records) are computed once, and the parts that are counts
        # in float32 (integers below 2²⁴ add exactly in any order), the value sums in float64.
        parts = [part for c in self.columns for part in c.parts()]
        counted = [isinstance(c, _MedianColumn) or i == 1 for c in self.columns for i in range(2)]
        self.tables: list[tuple[np.ndarray, np.dtype]] = []  # (distinct parts (C, U), their dtype)
        self.where: list[tuple[int, int]] = [(0, 0)] * len(parts)  # part → (table, column)
        largest = max((float(parts[i].max(initial=0)) for i, c in enumerate(counted) if c), default=0.0)
        exact32 = largest * float(sizes.max(initial=0)) < 2**24  # every weighted count stays below 2²⁴
        count_type = np.float32 if exact32 else np.float64
        for t, (kind, dtype) in enumerate(((False, np.float64), (True, count_type))):
            mine = [i for i, c in enumerate(counted) if c is kind]
            if not mine:
                self.tables.append((np.zeros((self.n_clusters, 0), dtype=dtype), np.dtype(dtype)))
                continue
            seen: dict[bytes, int] = {}  # a part's bytes → its column in the table
            kept = []
            for i in mine:
                column = seen.setdefault(parts[i].tobytes(), len(seen))
                if column == len(kept):
                    kept.append(parts[i])
                self.where[i] = (t, column)
            self.tables.append((np.column_stack(kept).astype(dtype), np.dtype(dtype)))

    def evaluate(self, weights: np.ndarray) -> np.ndarray:
        """(C, r) cluster weights (one column per resample) → (r, D, G): every statistic of every group
        under each resample."""
        r, g = weights.shape[1], len(self.sizes)
        sums = []
        for table, dtype in self.tables:
            w = weights.astype(dtype, copy=False)
            found = np.empty((table.shape[1], g, r))
            for i, (at, k) in enumerate(zip(self.starts, self.sizes, strict=True)):
                found[:, i] = table[at : at + k].T @ w[at : at + k]
            sums.append(found)
        counts = weights.astype(np.int32)  # integer draws: exact running sums, half the memory
        out = np.empty((r, len(self.columns), g))
        for j, column in enumerate(self.columns):
            (ta, ca), (tb, cb) = self.where[2 * j], self.where[2 * j + 1]
            out[:, j] = column.evaluate(counts, sums[ta][ca], sums[tb][cb]).T
        return out

    def intervals(self, seeds: Sequence[int], ci: CiSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo, hi, method), each (D, G)."""
        g, d, c = len(self.sizes), len(self.columns), self.n_clusters
        rngs = [np.random.default_rng(s) for s in seeds]
        step = max(1, _CELLS // max(c, len(self.values), 1))
        # Each group's own stream, as a bootstrap of it alone draws; a small group's resamples are
        # drawn at once (the stream is the same drawn in blocks or whole), a large one's per block.
        small = [
            bs.resample_weights(int(k), ci.resamples, rng).T if k * ci.resamples <= _CELLS // 8 else None
            for k, rng in zip(self.sizes, rngs, strict=True)
        ]
        boot = np.empty((ci.resamples, d, g))
        for start in range(0, ci.resamples, step):
            r = min(step, ci.resamples - start)
            weights = np.empty((c, r))
            for i, (rng, drawn) in enumerate(zip(rngs, small, strict=True)):
                at, k = self.starts[i], int(self.sizes[i])
                block = drawn[:, start : start + r] if drawn is not None else None
                weights[at : at + k] = block if block is not None else bs.resample_weights(k, r, rng).T
            boot[start : start + r] = self.evaluate(weights)
        estimate = self.evaluate(np.ones((c, 1)))[0].ravel()  # (D·G,)
        flat = boot.reshape(ci.resamples, d * g)
        alpha = 1.0 - ci.level
        levels = np.tile([alpha / 2, 1 - alpha / 2], (d * g, 1))
        used = np.full(d * g, ci.method, dtype=object)
        if ci.method == "bca":
            jack = np.stack([col.jackknife() for col in self.columns], axis=1)  # (C, D)
            accel = bs.acceleration(jack, self.owner, g).T.ravel()  # (D·G,), like estimate
            shifted = bs.bca_levels(bs.bias(flat, estimate), accel, levels[0])
            bad = np.isnan(shifted).any(axis=1) | np.tile(self.sizes < 3, d)
            levels = np.where(bad[:, None], levels, shifted)
            used[bad] = "percentile"
        bounds = bs.column_quantiles(flat, levels)
        bounds[np.isnan(estimate)] = np.nan
        return bounds[:, 0].reshape(d, g), bounds[:, 1].reshape(d, g), used.reshape(d, g)


class _MeanColumn:
    """The mean of one column over each group's weighted records (NaN values left out)."""

    def __init__(self, values: np.ndarray, batch: _Batch) -> None:
        ok = ~np.isnan(values)
        c = batch.n_clusters
        self.sums = np.bincount(batch.cluster, weights=np.where(ok, values, 0.0), minlength=c)
        self.counts = np.bincount(batch.cluster, weights=ok.astype(float), minlength=c)
        self.batch = batch

    def parts(self) -> tuple[np.ndarray, np.ndarray]:
        return self.sums, self.counts

    def evaluate(self, counts: np.ndarray, sums: np.ndarray, n: np.ndarray) -> np.ndarray:
        """(G, r): the weighted sums over the weighted counts."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return sums / n

    def jackknife(self) -> np.ndarray:
        """(C,): the group's mean with each cluster left out."""
        owner = self.batch.owner
        total = np.bincount(owner, weights=self.sums)[owner]
        count = np.bincount(owner, weights=self.counts)[owner]
        with np.errstate(invalid="ignore", divide="ignore"):
            return (total - self.sums) / (count - self.counts)


class _MedianColumn:
    """The median of one column over each group's weighted records: exactly ``np.median`` of the records
    a resample holds, each repeated as often as its pair was drawn (NaN values left out).

    Each group's valid records are sorted once. A resample's median is where the running sum of the
    weights, in that order, crosses half the total; it lies near the middle, so only a *window* around
    the middle is summed (the sum before the window and the total are linear in the weights and come
    with the means' products). The window spans 8 standard deviations of the crossing's position each
    way (that deviation is at most √(Σ n_c²)/2 for clusters of n_c records); a resample whose crossing
    falls outside is recomputed over the whole group, so the result is exact either way.
    """

    def __init__(self, values: np.ndarray, batch: _Batch, *, whole: bool = False) -> None:
        self.batch, self.values = batch, values
        ok = np.flatnonzero(~np.isnan(values))
        order = ok[np.lexsort((values[ok], batch.group[ok]))]  # by group, then value
        self.sorted_values = values[order]
        self.sorted_clusters = batch.cluster[order]
        self.sorted_groups = batch.group[order]
        c, g = batch.n_clusters, len(batch.sizes)
        self.counts = np.bincount(self.sorted_groups, minlength=g)  # valid records per group
        self.begins = np.cumsum(self.counts) - self.counts
        self.n_valid = np.bincount(self.sorted_clusters, minlength=c).astype(float)  # per cluster
        if whole:
            first, last = np.zeros(g, dtype=np.intp), self.counts
        else:
            spread = np.sqrt(np.bincount(batch.owner, weights=self.n_valid**2, minlength=g)) / 2
            half = np.ceil(_WINDOW_SIGMAS * spread).astype(np.intp) + _WINDOW_SLACK
            middle = self.counts // 2
            first = (middle - half).clip(min=0)
            last = np.minimum(middle + half, self.counts)
        self.first, self.length = first, last - first  # each group's window, in its sorted records
        local = np.arange(len(order)) - self.begins[self.sorted_groups]
        inside = (local >= first[self.sorted_groups]) & (local < last[self.sorted_groups])
        self.window = np.flatnonzero(inside)  # sorted positions, group by group
        self.window_clusters = self.sorted_clusters[self.window]
        self.window_begins = np.cumsum(self.length) - self.length
        ahead = local < first[self.sorted_groups]
        self.n_before = np.bincount(self.sorted_clusters[ahead], minlength=c).astype(float)
        self.whole = whole
        self._fallback: _MedianColumn | None = None

    def parts(self) -> tuple[np.ndarray, np.ndarray]:
        return self.n_before, self.n_valid

    def evaluate(self, counts: np.ndarray, before: np.ndarray, total: np.ndarray) -> np.ndarray:
        """(G, r) medians from the (C, r) integer weights, each group's weighted record count before its
        window ``before`` (G, r) and its weighted total ``total`` (G, r)."""
        g, r = total.shape
        out = np.full((g, r), np.nan)
        before, total = before.astype(np.int64), total.astype(np.int64)
        filled = np.flatnonzero(self.length)  # groups with a window: their rows start the reduceat
        outside = np.ones((g, r), dtype=bool)  # crossings not (yet) found inside a window
        if len(filled):
            outside[filled] = False
            w = len(self.window)
            wide = np.int64 if (w + 1) * r > 2**31 // max(int(total.max(initial=0)), 1) else np.int32
            running = np.zeros((w + 1, r), dtype=wide)
            np.cumsum(counts[self.window_clusters], axis=0, out=running[1:])
            start = running[self.window_begins]  # (G, r): the running sum where each window starts
            rows = np.ascontiguousarray(running.T)  # each resample's running sums, contiguous
            middle = []
            for pos in ((total - 1) // 2, total // 2):
                # Position pos holds the first record whose sum (before + running − start) exceeds pos;
                # one binary search per resample over its own row (which stays in cache) finds it for
                # every group at once, since the row is non-decreasing across the groups.
                target = np.ascontiguousarray((start + pos - before).T)  # (r, G), in running-sum terms
                found = np.empty((r, g), dtype=np.intp)
                for i in range(r):
                    found[i] = np.searchsorted(rows[i], target[i], side="right")
                ahead = (found - 1 - self.window_begins).T[filled]  # window records before it
                outside[filled] |= (pos[filled] < before[filled]) | (ahead >= self.length[filled, None])
                at = self.begins[filled, None] + self.first[filled, None] + ahead
                middle.append(self.sorted_values[at.clip(0, len(self.sorted_values) - 1)])
            out[filled] = 0.5 * (middle[0] + middle[1])
        empty = total <= 0
        outside &= ~empty
        if outside.any():  # a crossing outside its window: that resample, over the whole group
            if self._fallback is None:
                self._fallback = _MedianColumn(self.values, self.batch, whole=True)
            rows = np.flatnonzero(outside.any(axis=0))
            whole = self._fallback.evaluate(counts[:, rows], np.zeros((g, len(rows))), total[:, rows])
            out[:, rows] = np.where(outside[:, rows], whole, out[:, rows])
        out[empty] = np.nan
        return out

    def jackknife(self) -> np.ndarray:
        """(C,): each group's median with each of its clusters' records left out.

        The q-th remaining order statistic is at the smallest position t with t = q + #{removed
        positions ≤ t}; iterating that map from t = q reaches it in at most (records of the cluster
        + 1) steps."""
        batch = self.batch
        c, owner, m = batch.n_clusters, batch.owner, len(self.sorted_values)
        out = np.full(c, np.nan)
        per_cluster = np.bincount(self.sorted_clusters, minlength=c)  # valid records of each cluster
        remaining = self.counts[owner] - per_cluster  # (C,)
        width = int(per_cluster.max(initial=0))
        # The positions (within its group's sorted records) of each cluster's records, padded high.
        removed = np.full((c, max(width, 1)), np.iinfo(np.int64).max // 2)
        if m:
            by_cluster = np.argsort(self.sorted_clusters, kind="stable")
            slot = np.arange(m) - (np.cumsum(per_cluster) - per_cluster)[self.sorted_clusters[by_cluster]]
            removed[self.sorted_clusters[by_cluster], slot] = (
                by_cluster - self.begins[self.sorted_groups[by_cluster]]
            )
        defined = remaining > 0
        if not defined.any():
            return out
        middle = []
        for q in ((remaining - 1) // 2, remaining // 2):
            q = q.clip(min=0)
            t = q.copy()
            for _ in range(width + 1):
                t = q + (removed <= t[:, None]).sum(axis=1)
            middle.append(self.sorted_values[(self.begins[owner] + t).clip(0, m - 1)])
        out[defined] = 0.5 * (middle[0][defined] + middle[1][defined])
        return out
