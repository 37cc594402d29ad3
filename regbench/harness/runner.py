"""Expands a run spec into jobs with stable keys and executes the ones not yet in the store.

The harness, not the registrar, measures time, catches failures and validates each output. A registrar
that raises becomes a ``failed`` record; a pair that cannot be loaded becomes a ``skipped`` record; the run
goes on either way. Jobs run one at a time in this process (the ``local`` executor); process isolation
and distributed executors plug in at :func:`execute`.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from regbench.dataset import Dataset
from regbench.errors import ConfigError, InvalidInputError, PairLoadError, RegbenchError
from regbench.geometry import Normalizer, rigid_defect
from regbench.harness.preprocess import Pipeline, object_inliers, relative_outliers
from regbench.harness.registry import dataset_class
from regbench.harness.runspec import RunSpec
from regbench.harness.specs import RegistrarSpec, apply_param_overrides, resolve
from regbench.harness.store import RecordStore
from regbench.harness.threads import apply_threads
from regbench.metrics import compute_metrics
from regbench.perturb import PerturbationSpec, job_rng, subsample
from regbench.registrar import Registrar
from regbench.success import SuccessCriterion, parse_success
from regbench.types import MetricValue, Pair, PointCloud, Record

log = logging.getLogger("regbench")


@dataclass(frozen=True)
class Job:
    """One registrar on one pair, cell and repeat. ``key`` is stable across runs of the same spec."""

    key: str
    label: str
    pair_id: str
    cell: str
    repeat: int
    preprocess: str = ""


@dataclass
class PreparedRun:
    """A run spec with every name resolved and every registrar built and checked."""

    spec: RunSpec
    dataset: Dataset
    registrars: dict[str, RegistrarSpec]
    built: dict[str, Registrar]
    cells: list[PerturbationSpec]
    pipelines: list[Pipeline]
    criterion: SuccessCriterion
    jobs: list[Job]
    threads: int
    devices: dict[str, str]
    input_hash: str

    def registrar_params(self) -> dict[str, Any]:
        """Label → recorded params, name and kind (for run.json)."""
        return {
            label: {"name": spec.name, "kind": spec.kind, "params": spec.params()}
            for label, spec in self.registrars.items()
        }


def job_key(label: str, dataset: str, pair_id: str, cell: str, repeat: int, preprocess: str = "") -> str:
    """A stable, readable job key: ``label|dataset|pair|cell|preprocess|r<repeat>``."""
    return f"{label}|{dataset}|{pair_id}|{cell}|{preprocess}|r{repeat}"


def _check_device(device: str) -> None:
    if device == "cpu":
        return
    try:
        import torch
    except ImportError:
        raise ConfigError(f"--device {device}: torch is not installed", hint="use --device cpu") from None
    if not torch.cuda.is_available():
        raise ConfigError(f"--device {device}: no CUDA device is available here", hint="use --device cpu")


def open_dataset(spec: RunSpec) -> Dataset:
    """Build the dataset of a spec (DatasetError / ConfigError when it cannot be opened)."""
    cls = dataset_class(spec.dataset)
    kwargs: dict[str, Any] = {"pairs": spec.pairs, "points": spec.points, "seed": spec.seed}
    kwargs.update(spec.dataset_options)
    if spec.dataset_root is not None:
        kwargs["root"] = spec.dataset_root
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"dataset {spec.dataset!r}: {exc}") from exc


def prepare(spec: RunSpec) -> PreparedRun:
    """Resolve and validate everything; any problem raises before a single job runs."""
    spec.validate()
    if spec.normalize is not None and spec.normalize not in NORMALIZERS:
        raise ConfigError(f"--normalize {spec.normalize!r}: unknown", hint=f"one of {', '.join(NORMALIZERS)}")
    threads = spec.resolved_threads()
    apply_threads(threads)
    _check_device(spec.device)
    labels = list(dict.fromkeys(spec.methods))
    registrars = {label: resolve(label, spec.variants) for label in labels}
    apply_param_overrides(registrars, spec.params)
    built = {label: rs.build() for label, rs in registrars.items()}
    dataset = open_dataset(spec)
    perturb = spec.perturb if spec.perturb is not None else [dataset.default_perturbation]
    cells = [PerturbationSpec.parse(p) for p in (perturb or [""])]
    criterion = parse_success(spec.success or dataset.default_success)
    cell_ids = list(dict.fromkeys(c.canonical() for c in cells))
    if len(cell_ids) != len(cells):
        raise ConfigError("two --perturb cells are the same after normalisation", hint=", ".join(cell_ids))
    pipelines = [Pipeline.parse(p) for p in (spec.preprocess or [""])]
    pre_ids = list(dict.fromkeys(p.canonical() for p in pipelines))
    if len(pre_ids) != len(pipelines):
        raise ConfigError(
            "two --preprocess pipelines are the same after normalisation", hint=", ".join(pre_ids)
        )
    jobs = [
        Job(job_key(label, dataset.name, pid, cell, r, pre), label, pid, cell, r, pre)
        for pid in dataset.pair_ids()
        for cell in cell_ids
        for r in range(spec.repeats)
        for pre in pre_ids
        for label in labels
    ]
    devices = {
        label: (spec.device if spec.device.split(":")[0] in reg.info.devices else "cpu")
        for label, reg in built.items()
    }
    return PreparedRun(
        spec,
        dataset,
        registrars,
        built,
        cells,
        pipelines,
        criterion,
        jobs,
        threads,
        devices,
        dataset.input_hash(),
    )


ProgressCallback = Callable[[Job, Record], None]


@dataclass
class Outcome:
    """Counts of what :func:`execute` wrote."""

    written: int = 0
    failed: int = 0
    skipped_pairs: list[str] = field(default_factory=list)
    interrupted: threading.Event | None = field(default=None, repr=False)
    warned: set[tuple[Any, ...]] = field(default_factory=set, repr=False)


def setup_registrars(prepared: PreparedRun) -> dict[str, float]:
    """Call each registrar's ``setup`` once, timed apart from registration (seconds per label)."""
    times = {}
    for label, registrar in prepared.built.items():
        t0 = time.perf_counter()
        try:
            registrar.setup(prepared.devices[label])
        except RegbenchError:
            raise
        except Exception as exc:
            raise ConfigError(f"{label}: setup failed: {type(exc).__name__}: {exc}") from exc
        times[label] = time.perf_counter() - t0
    return times


Group = tuple[str, int, dict[str, list[Job]]]


def _groups(prepared: PreparedRun, done: set[str]) -> Iterator[tuple[str, list[Group]]]:
    """Jobs still to run, grouped by pair, then by (cell, repeat), then by preprocessing, in spec order."""
    by_pair: dict[str, dict[tuple[str, int], dict[str, list[Job]]]] = {}
    for job in prepared.jobs:
        if job.key not in done:
            cells = by_pair.setdefault(job.pair_id, {})
            cells.setdefault((job.cell, job.repeat), {}).setdefault(job.preprocess, []).append(job)
    for pid, cells in by_pair.items():
        yield pid, [(cell, r, pres) for (cell, r), pres in cells.items()]


def execute(
    prepared: PreparedRun,
    store: RecordStore,
    *,
    setup_times: dict[str, float],
    on_record: ProgressCallback | None = None,
) -> Outcome:
    """Run every job whose key is not yet in ``store``; write each record as it finishes.

    The first Ctrl-C (SIGINT) stops the run after the job in progress has been recorded, by raising
    KeyboardInterrupt between jobs; a second one ends the process at once. Either way the store holds every
    finished job exactly once (one transaction per record).
    """
    with _interrupt_between_jobs(store.path.parent) as interrupted:
        return _execute(prepared, store, setup_times, on_record, interrupted)


@contextmanager
def _interrupt_between_jobs(run_dir: Path) -> Iterator[threading.Event]:
    """Turn the first SIGINT into a flag checked between jobs; a second one kills the process at once.

    Python cannot interrupt native code (Open3D's C++ loops), and a KeyboardInterrupt raised while it
    returns can crash the process, so the first interrupt waits for the job in progress. The second gets
    the default action (the process ends there); the store is transactional, so every record written
    before stays intact and ``--resume`` continues.
    """
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        flag.set()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        log.warning(
            "interrupt: stopping after the job in progress (Ctrl-C again to stop now; the records "
            "written so far are safe, resume with: regbench run --resume %s)",
            run_dir,
        )

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _execute(
    prepared: PreparedRun,
    store: RecordStore,
    setup_times: dict[str, float],
    on_record: ProgressCallback | None,
    interrupted: threading.Event,
) -> Outcome:
    outcome = Outcome(interrupted=interrupted)
    cells = {c.canonical(): c for c in prepared.cells}
    pipelines = {p.canonical(): p for p in prepared.pipelines}
    measure_ro = any(prepared.pipelines)
    ds, spec = prepared.dataset, prepared.spec
    default_tau = ds.default_tau()
    taus = spec.taus or ds.default_taus()
    if not taus:
        log.warning("no τ for dataset %s: hit rate and inlier RMSE are left out (pass --tau METRES)", ds.name)
    for pair_id, groups in _groups(prepared, store.keys()):
        try:
            base = ds.load(pair_id)
        except (PairLoadError, InvalidInputError) as exc:
            log.warning("pair %s skipped: %s", pair_id, exc)
            outcome.skipped_pairs.append(pair_id)
            for _, _, pres in groups:
                for job in (j for jobs in pres.values() for j in jobs):
                    _write(store, outcome, _skipped_record(prepared, job, exc), job, on_record)
            continue
        for cell, r, pres in groups:
            rng = job_rng(spec.seed, pair_id, cell, r)
            try:
                pair = base
                if spec.points is not None and not ds.samples_points:
                    pair = subsample(pair, spec.points, rng=rng)
                pair = cells[cell].apply(pair, rng)
                _warn_if_fewer_points(pair, outcome)
            except RegbenchError as exc:  # e.g. overlap cropping on a pair without GT
                log.warning("pair %s, cell %r skipped: %s", pair_id, cell, exc)
                outcome.skipped_pairs.append(pair_id)
                for job in (j for jobs in pres.values() for j in jobs):
                    _write(store, outcome, _skipped_record(prepared, job, exc), job, on_record)
                continue
            for pre, jobs in pres.items():
                ready, extra = _preprocess(
                    pair, pipelines[pre], margin=2.0 * (default_tau or 0.05), measure_ro=measure_ro
                )
                for job in jobs:
                    record = _run_job(prepared, job, ready, taus, setup_times[job.label], extra)
                    _write(store, outcome, record, job, on_record)
    return outcome


def _warn_if_fewer_points(pair: Pair, outcome: Outcome) -> None:
    """A cloud with fewer points than asked for is used whole (its real count is in the record's
    perturbation values); say so once per pair and request."""
    requested = pair.meta.get("perturb:points")
    for side in ("source", "target"):
        actual = pair.meta.get(f"perturb:points_actual_{side}")
        key = (pair.pair_id, side, requested)
        if requested is not None and actual is not None and actual < requested and key not in outcome.warned:
            outcome.warned.add(key)
            log.warning(
                "pair %s: the %s has %s points, fewer than the %s asked for; it is used whole",
                pair.pair_id,
                side,
                actual,
                requested,
            )


def _write(
    store: RecordStore, outcome: Outcome, record: Record, job: Job, on_record: ProgressCallback | None
) -> None:
    store.add(record)
    outcome.written += 1
    outcome.failed += record.status == "failed"
    if on_record:
        on_record(job, record)
    if outcome.interrupted is not None and outcome.interrupted.is_set():
        raise KeyboardInterrupt


def _base_record(prepared: PreparedRun, job: Job, **fields: Any) -> Record:
    rs = prepared.registrars[job.label]
    return Record(
        job_key=job.key,
        registrar_label=job.label,
        registrar_name=rs.name,
        registrar_params=rs.params(),
        preprocess=job.preprocess,
        dataset=prepared.dataset.name,
        dataset_version=prepared.dataset.version,
        input_hash=prepared.input_hash,
        pair_id=job.pair_id,
        cell=job.cell,
        repeat=job.repeat,
        seed=prepared.spec.seed,
        threads=prepared.threads,
        device=prepared.devices[job.label],
        **fields,
    )


def _skipped_record(prepared: PreparedRun, job: Job, exc: Exception) -> Record:
    return _base_record(
        prepared, job, status="skipped", error_type=type(exc).__name__, error_message=str(exc)
    )


def _perturbation_values(pair: Pair) -> dict[str, Any]:
    return {k: v for k, v in pair.meta.items() if k.startswith("perturb:")}


@dataclass
class _Preprocessed:
    """What preprocessing adds to each record of one (pair, cell, repeat, pipeline)."""

    seconds: float | None = None
    stage_times: dict[str, float] = field(default_factory=dict)
    metrics: list[MetricValue] = field(default_factory=list)


def _preprocess(
    pair: Pair, pipeline: Pipeline, *, margin: float, measure_ro: bool
) -> tuple[Pair, _Preprocessed]:
    """Apply a pipeline (timed apart) and measure relative outliers of the source before and after.

    Relative outliers need to know which points are the object: labels, else the target's oriented box
    carried into the source frame by the GT (inflated by ``margin`` metres). They are measured when the
    source is labelled or ``measure_ro`` (the run compares pipelines), and left out when neither labels
    nor GT say what the object is.
    """
    extra = _Preprocessed()
    ready = pair
    if pipeline:
        t0 = time.perf_counter()
        ready, extra.stage_times = pipeline.apply(pair)
        extra.seconds = time.perf_counter() - t0
    if measure_ro or pair.source.labels is not None:
        before = object_inliers(pair, pair.source, margin=margin)
        after = object_inliers(ready, ready.source, margin=margin)
        if before is not None and after is not None:
            ro_in, ro_out = relative_outliers(before), relative_outliers(after)
            extra.metrics = [
                MetricValue("ro_in", ro_in, "1"),
                MetricValue("ro_out", ro_out, "1"),
                MetricValue("delta_ro", ro_in - ro_out, "1"),
            ]
    return ready, extra


NORMALIZERS = {"unit-cube": Normalizer.unit_cube, "unit-sphere": Normalizer.unit_sphere}


def _normalized(pair: Pair, name: str) -> tuple[Pair, Normalizer]:
    """The pair in normalised coordinates (one (c, s) from the target for both clouds, GT and init)."""
    norm = NORMALIZERS[name](pair.target.points)

    def move(cloud: PointCloud) -> PointCloud:
        return PointCloud(norm.points(cloud.points), cloud.normals, cloud.colors, cloud.labels)

    T_gt = None if pair.T_gt is None else norm.transform(pair.T_gt)
    return pair.replace(
        source=move(pair.source),
        target=move(pair.target),
        T_gt=T_gt,
        T_init=norm.transform(pair.T_init),
        scale=1.0,
    ), norm


def _run_job(
    prepared: PreparedRun, job: Job, pair: Pair, taus: list[float], setup_s: float, extra: _Preprocessed
) -> Record:
    """Register one pair, validate the output and score it (in metres, whatever the registrar saw)."""
    registrar = prepared.built[job.label]
    rng = job_rng(prepared.spec.seed, "register", job.pair_id, job.cell, job.repeat)
    seen, norm, meta = pair, None, {k: v for k, v in pair.meta.items() if not k.startswith("perturb:")}
    if prepared.spec.normalize:
        seen, norm = _normalized(pair, prepared.spec.normalize)
        # Under normalisation the pair scale is s: rte_norm is the error in normalised units.
        pair = pair.replace(scale=norm.scale)
        meta |= {"normalize": prepared.spec.normalize, "normalize_scale": norm.scale}
        spec = prepared.registrars[job.label]
        if spec.has_lengths:  # lengths are written in metres: divide them by s for this pair
            registrar = spec.build(length_scale=1.0 / norm.scale)
    common: dict[str, Any] = {
        "perturbation": _perturbation_values(pair),
        "meta": meta,
        "T_init": pair.T_init,
        "T_gt": pair.T_gt,
        "scale": pair.scale,
        "n_source": len(pair.source),
        "n_target": len(pair.target),
        "time_setup_s": setup_s,
        "time_preprocess_s": extra.seconds,
    }
    t0 = time.perf_counter()
    try:
        result = registrar.register(seen.source, seen.target, init=seen.T_init.copy(), rng=rng)
        elapsed = time.perf_counter() - t0
        T = np.asarray(result.T, dtype=np.float64)
        defect = rigid_defect(T)
        if defect is not None:
            raise InvalidOutputError(f"the estimated transform {defect}")
        if norm is not None:
            T = norm.denormalize_transform(T)
    except Exception as exc:  # a registrar's bug must not stop the run
        elapsed = time.perf_counter() - t0
        log.warning("%s on pair %s failed: %s: %s", job.label, job.pair_id, type(exc).__name__, exc)
        log.debug("traceback of %s:\n%s", job.key, traceback.format_exc())
        return _base_record(
            prepared,
            job,
            status="failed",
            error_type=type(exc).__name__,
            error_message=str(exc),
            time_register_s=elapsed,
            **common,
        )
    return _base_record(
        prepared,
        job,
        status="ok",
        T_est=T,
        converged=bool(result.converged),
        iterations=result.iterations,
        time_register_s=elapsed,
        stage_times={**{f"preprocess.{k}": v for k, v in extra.stage_times.items()}, **result.stage_times},
        diagnostics=dict(result.diagnostics),
        metrics=[*compute_metrics(pair, T, taus=taus), *extra.metrics],
        **common,
    )


class InvalidOutputError(RegbenchError):
    """A registrar returned something that is not a rigid 4×4 transform."""
