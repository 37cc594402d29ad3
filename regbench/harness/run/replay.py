"""A record's pair rebuilt from its run folder, as the registrar received it.

A record stores transforms and metrics, not clouds. The clouds are regenerated: the run's dataset is reopened
from the spec in ``run.json``, the pair loaded, then the job's steps are repeated by the function
:mod:`regbench.harness.run.execute` runs them with (:func:`~regbench.harness.run.execute.job_pair`: the
subsample to ``--points``, the perturbation cell, on the job's random stream), then the record's preprocessing
pipeline. The record's own ``T_init``, ``T_gt`` and point counts are compared with the rebuilt pair's, so a
pair that no longer comes out the same (the data or the code changed since the run) is an error, never a
silently different picture.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from regbench.dataset import Dataset
from regbench.errors import ConfigError
from regbench.harness.run.execute import job_pair
from regbench.harness.run.plan import open_dataset
from regbench.harness.spec.preprocess import Pipeline
from regbench.harness.spec.runspec import RunSpec
from regbench.perturb import PerturbationSpec
from regbench.types import Pair

#: Transforms of the rebuilt pair may differ from the stored ones by float round-off only.
_TRANSFORM_TOL = 1e-9


def open_run_dataset(info: Mapping[str, Any], where: str) -> tuple[RunSpec, Dataset]:
    """The spec and dataset of a run from its ``run.json`` contents (``where`` names the folder)."""
    try:
        spec = RunSpec.from_dict(dict(info.get("spec", {})))
    except ConfigError as exc:
        raise ConfigError(f"{where}/run.json is corrupt: {exc.message}") from exc
    return spec, open_dataset(spec)


def rebuild_pair(
    spec: RunSpec, dataset: Dataset, pair_id: str, cell: str, repeat: int, preprocess: str = ""
) -> Pair:
    """The pair of one job (``pair_id``, perturbation ``cell``, ``repeat``, ``preprocess`` label) exactly
    as its registrar got it; see the module doc for the steps."""
    base = dataset.load(pair_id)
    pair = job_pair(base, spec, dataset, PerturbationSpec.parse(cell), (pair_id, cell, repeat))
    pipeline = Pipeline.parse(preprocess)
    if pipeline:
        pair, _, _ = pipeline.run(pair, seed=spec.seed)
    return pair


def check_rebuilt(pair: Pair, record: Mapping[str, Any], where: str) -> None:
    """ConfigError when the rebuilt ``pair`` is not the one the stored ``record`` was made on."""
    problems = []
    for name in ("T_init", "T_gt"):
        stored, rebuilt = record.get(name), getattr(pair, name)
        if (stored is None) != (rebuilt is None) or (
            stored is not None and not np.allclose(stored, rebuilt, rtol=0, atol=_TRANSFORM_TOL)
        ):
            problems.append(name)
    for side in ("source", "target"):
        stored = record.get(f"n_{side}")
        if stored is not None and not _isnan(stored) and int(stored) != len(getattr(pair, side)):
            problems.append(f"{side} point count ({len(getattr(pair, side))} now, {int(stored)} recorded)")
    if problems:
        raise ConfigError(
            f"{where}: the pair rebuilt from the run's dataset differs from the recorded one "
            f"({', '.join(problems)}); the data or regbench changed since the run",
            hint="re-run it to draw what the registrars see now",
        )


def _isnan(value: Any) -> bool:
    return isinstance(value, float) and np.isnan(value)
