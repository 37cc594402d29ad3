"""Job planning: a run spec becomes a :class:`PreparedRun` (every name resolved, every registrar built,
the dataset opened) and its list of :class:`Job` with stable keys. Nothing runs here; see
:mod:`regbench.harness.run.execute` for that.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from regbench.dataset import Dataset
from regbench.errors import ConfigError, RegbenchError
from regbench.geometry import Normalizer
from regbench.harness.spec.preprocess import Pipeline
from regbench.harness.spec.registry import dataset_class
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.spec.specs import RegistrarSpec, apply_param_overrides, resolve
from regbench.harness.spec.threads import ThreadSetting, apply_threads
from regbench.perturb import PerturbationSpec
from regbench.registrar import Registrar
from regbench.success import SuccessCriterion, parse_success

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


@dataclass(frozen=True)
class SetupFailure:
    """Why a registrar's ``setup`` raised: the exception's type name, the reason (``LABEL: setup failed:
    …``) and its hint (a RegbenchError's). Small and picklable: a worker sends it to the parent."""

    error_type: str
    message: str
    hint: str | None = None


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
    #: What was put in force for the run's threads (count and pinned cores), recorded in run.json.
    thread_setting: ThreadSetting | None = None
    #: Label → why its ``setup`` raised (filled by :func:`setup_registrars`): its jobs become ``failed``
    #: records and the other registrars run.
    setup_failures: dict[str, SetupFailure] = field(default_factory=dict)

    def registrar_params(self) -> dict[str, Any]:
        """Label → recorded params, name and kind (for run.json)."""
        return {
            label: {"name": spec.name, "kind": spec.kind, "params": spec.params()}
            for label, spec in self.registrars.items()
        }


def job_key(label: str, dataset: str, pair_id: str, cell: str, repeat: int, preprocess: str = "") -> str:
    """A stable, readable job key: ``label|dataset|pair|cell|preprocess|r<repeat>``."""
    return f"{label}|{dataset}|{pair_id}|{cell}|{preprocess}|r{repeat}"


def plan_jobs(
    dataset: str,
    pair_ids: Sequence[str],
    labels: Sequence[str],
    cells: Sequence[str],
    repeats: int,
    pipelines: Sequence[str],
) -> list[Job]:
    """Every job of ``labels`` × ``cells`` (canonical perturbation specs) × ``pipelines`` (canonical
    preprocessing pipelines, ``""``: none) on each pair, ``repeats`` times: the one planner of runs and
    sweeps, so no kind of run can leave a dimension out of its job keys.

    Pair by pair, then cell, repeat, pipeline and label (the order a run has always executed in); a
    sweep plans each (label, cell) of a round with one call, keeping a cell's jobs together.
    """
    return [
        Job(job_key(label, dataset, pid, cell, r, pre), label, pid, cell, r, pre)
        for pid in pair_ids
        for cell in cells
        for r in range(repeats)
        for pre in pipelines
        for label in labels
    ]


def pipeline_ids(prepared: PreparedRun) -> list[str]:
    """The canonical ids of a prepared run's preprocessing pipelines (``""``: none), in its order."""
    return [p.canonical() for p in prepared.pipelines]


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


def prepare(spec: RunSpec, *, concurrency: int = 1, in_process: bool = True) -> PreparedRun:
    """Resolve and validate everything; any problem raises before a single job runs.

    ``concurrency`` jobs run at once (the default threads per job are the cores divided by it). Unless
    ``in_process``, the jobs run in worker processes, which pin their own cores (``--pin-cores``): this
    process then sizes its pools but pins nothing.
    """
    spec.validate()
    if spec.normalize is not None and spec.normalize not in NORMALIZERS:
        raise ConfigError(f"--normalize {spec.normalize!r}: unknown", hint=f"one of {', '.join(NORMALIZERS)}")
    threads = spec.resolved_threads(concurrency)
    pin = bool(getattr(spec, "pin_cores", False)) and in_process
    apply_threads(threads, pin_cores=pin)  # before the registrars' libraries start their pools
    _check_device(spec.device)
    labels = list(dict.fromkeys(spec.methods))
    registrars = {label: resolve(label, spec.variants) for label in labels}
    apply_param_overrides(registrars, spec.params)
    built = {label: rs.build() for label, rs in registrars.items()}
    # Building imported Open3D / torch: size the pools they loaded (the pinning is kept as chosen above).
    thread_setting = apply_threads(threads, pin_cores=pin)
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
    jobs = plan_jobs(dataset.name, dataset.pair_ids(), labels, cell_ids, spec.repeats, pre_ids)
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
        thread_setting,
    )


def for_worker(prepared: PreparedRun) -> PreparedRun:
    """What a worker process needs of a prepared run, small and picklable: no built registrars, no
    dataset object, no job list (each worker rebuilds the first two with :func:`rebuild`)."""
    return replace(prepared, dataset=None, built={}, jobs=[], thread_setting=None)  # type: ignore[arg-type]


def rebuild(light: PreparedRun) -> PreparedRun:
    """In a worker: the prepared run of :func:`for_worker` with its threads set (and cores pinned, with
    ``--pin-cores``), its registrars built and its dataset opened, as :func:`prepare` did in the parent."""
    pin = bool(light.spec.pin_cores)
    apply_threads(light.threads, pin_cores=pin)
    built = {label: rs.build() for label, rs in light.registrars.items()}
    setting = apply_threads(light.threads, pin_cores=pin)
    return replace(light, dataset=open_dataset(light.spec), built=built, thread_setting=setting)


def setup_registrars(prepared: PreparedRun) -> dict[str, float]:
    """Call each registrar's ``setup`` once, timed apart from registration (seconds per label).

    A setup that raises does not stop the others: its label goes into ``prepared.setup_failures`` (the
    exception's type and reason) and its jobs become ``failed`` records (:mod:`regbench.harness.run.execute`);
    :func:`check_setups` refuses the run when no registrar could set up. KeyboardInterrupt and SystemExit
    are not a setup's failure here (nothing runs yet: a Ctrl-C now stops before the run folder exists).
    """
    times = {}
    for label, registrar in prepared.built.items():
        t0 = time.perf_counter()
        try:
            registrar.setup(prepared.devices[label])
        except Exception as exc:
            reason = exc.message if isinstance(exc, RegbenchError) else f"{type(exc).__name__}: {exc}"
            hint = exc.hint if isinstance(exc, RegbenchError) else None
            prepared.setup_failures[label] = SetupFailure(
                type(exc).__name__, f"{label}: setup failed: {reason}", hint
            )
            log.debug("setup of %s failed:\n%s", label, traceback.format_exc())
        times[label] = time.perf_counter() - t0
    return times


def check_setups(prepared: PreparedRun) -> None:
    """After the executor started: ConfigError (the first reason) when every registrar's setup failed —
    nothing could be measured — else one warning per registrar that failed (its jobs are recorded
    ``failed`` with the reason, and the others run)."""
    failures = prepared.setup_failures
    if not failures:
        return
    if set(failures) >= set(prepared.registrars):
        first = next(iter(failures.values()))
        raise ConfigError(first.message, hint=first.hint)
    for label, failure in failures.items():
        n = sum(job.label == label for job in prepared.jobs)
        log.warning("%s; its %d job(s) are recorded as failed, the other registrars run", failure.message, n)


NORMALIZERS = {"unit-cube": Normalizer.unit_cube, "unit-sphere": Normalizer.unit_sphere}
