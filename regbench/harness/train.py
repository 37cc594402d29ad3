"""``regbench train``: train a learned registrar on generated pairs, through its training hooks.

The harness owns the data and the optimisation; the registrar owns the model and the loss
(:class:`~regbench.registrar.Registrar` ``training_*`` hooks), so ``methods/`` never imports ``datasets/``.

* Data: the dataset's pairs are loaded once (``train_pairs + val_pairs`` of them, e.g. procedural shapes
  from ``synthetic``); the last ``val_pairs`` are the validation split. Every epoch draws a fresh
  perturbation for each training pair (``job_rng(seed, "train", epoch, i)``) and a fresh order; the
  validation pairs keep one fixed perturbation (``job_rng(seed, "val", i)``), so validation numbers are
  comparable across epochs, sessions and networks.
* Optimiser: Adam (lr, weight decay). After every epoch the validation loss and pose error are measured,
  and the weights with the lowest validation pose error (or loss, ``select``) are written to ``out`` in
  the registrar's weight format, with a training card (``out`` with ``.card.json``) and a loss-curve
  PNG (``.loss.png``) beside it.
* Resume: ``resume=True`` continues from ``out`` itself: its weights, epoch count, history and wall time
  (the optimiser's moments restart). ``max_minutes`` stops at the first epoch end past the budget, so a
  long training is a chain of short sessions. A resumed session may change the training perturbation or
  the learning rate freely; if it changes what the validation numbers measure (the split, its
  perturbation, the params, the batch size), the resumed checkpoint and the untrained network are first
  measured again on the new split, so that "best" and "untrained" always refer to the split in use; the
  session's entry in the card records both, and the curve marks the change.
"""

from __future__ import annotations

import json
import math
import shlex
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from regbench.dataset import Dataset
from regbench.errors import ConfigError
from regbench.harness.registry import dataset_class
from regbench.harness.session import RunInterrupted, catch_sigint
from regbench.harness.specs import resolve
from regbench.harness.train_card import (
    CONVERGED_POSE_ERROR,
    CardWriter,
    EpochStats,
    card_path,
    curve_path,
    previous_card,
    validation_split,
)
from regbench.perturb import PerturbationSpec, job_rng
from regbench.registrar import Registrar
from regbench.types import Pair

__all__ = ["TrainOutcome", "TrainSpec", "card_path", "curve_path", "train"]


@dataclass
class TrainSpec:
    """Everything one training needs; the card records all of it.

    Attributes:
        registrar: a registrar label (``NAME`` or ``NAME@PRESET``); it must be ``trainable``.
        params: params set on it (e.g. ``{"num_points": 512}``).
        out: the checkpoint to write (and, with ``resume``, to continue from).
        dataset: dataset name; ``dataset_options`` its options (e.g. families, points).
        train_pairs, val_pairs: sizes of the two splits.
        epochs: total epochs (a resumed run continues up to this count).
        batch_size, lr, weight_decay: default to the registrar's ``training_defaults``.
        perturbation: spec of the training perturbation (default: the registrar's).
        val_perturbation: spec of the validation perturbation (default: the registrar's validation spec,
            else the training one).
        seed: data seed (perturbations, order, resampling) and the random init (``weights_seed``).
        device: torch device.
        max_minutes: stop at the first epoch end after this much wall time in this call.
        select: what picks the best epoch: ``pose_error`` (validation mean ‖G·igt − I‖²_F, default:
            comparable across networks and losses) or ``loss`` (the registrar's own validation loss).
        command: the command line, recorded in the card.
    """

    registrar: str
    out: Path
    params: dict[str, Any] = field(default_factory=dict)
    dataset: str = "synthetic"
    dataset_options: dict[str, Any] = field(default_factory=dict)
    train_pairs: int = 512
    val_pairs: int = 256  # the mean pose error is heavy-tailed: 64 pairs disagree by tens of per cent
    epochs: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    weight_decay: float | None = None
    perturbation: str | None = None
    val_perturbation: str | None = None
    seed: int = 0
    device: str = "cpu"
    max_minutes: float | None = None
    resume: bool = False
    select: str = "pose_error"
    command: str = ""


@dataclass
class TrainOutcome:
    """What :func:`train` did: the card it wrote and whether the epoch target was reached."""

    card: dict[str, Any]
    checkpoint: Path
    finished: bool
    stopped_early: str | None = None


Progress = Callable[[str, int, int, float], None]


def _noop(stage: str, done: int, total: int, loss: float) -> None:
    pass


def _check_spec(spec: TrainSpec) -> None:
    for name in ("train_pairs", "val_pairs"):
        value = getattr(spec, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"train: {name.replace('_', '-')} must be an integer ≥ 1, got {value!r}")
    if spec.epochs is not None and (isinstance(spec.epochs, bool) or spec.epochs < 1):
        raise ConfigError(f"train: epochs must be an integer ≥ 1, got {spec.epochs!r}")
    if spec.select not in ("pose_error", "loss"):
        raise ConfigError(f"train: select must be pose_error or loss, got {spec.select!r}")
    if spec.max_minutes is not None and not spec.max_minutes > 0:
        raise ConfigError(f"train: max-minutes must be > 0, got {spec.max_minutes!r}")


def _build(spec: TrainSpec, *, from_checkpoint: bool) -> tuple[Registrar, dict[str, Any]]:
    rspec = resolve(spec.registrar)
    if len(rspec.steps) != 1:
        raise ConfigError(f"train: {spec.registrar!r} is a chain; train one registrar at a time")
    step = rspec.steps[0]
    if not getattr(step.cls, "trainable", False):
        raise ConfigError(
            f"train: {step.name!r} is not trainable", hint="trainable: the registrars of kind 'learned'"
        )
    for key, value in spec.params.items():
        rspec.set_param(key, value)
    # Training starts from the seeded random init (or, resuming, from the checkpoint).
    rspec.set_param("weights", str(spec.out) if from_checkpoint else "random")
    rspec.set_param("weights_seed", spec.seed)
    registrar = rspec.build()
    return registrar, dict(rspec.steps[0].params)


def _open_dataset(spec: TrainSpec) -> Dataset:
    options = {"pairs": spec.train_pairs + spec.val_pairs, "seed": spec.seed, **spec.dataset_options}
    cls = dataset_class(spec.dataset)
    try:
        return cls(**options)
    except TypeError as exc:
        raise ConfigError(f"dataset {spec.dataset!r}: {exc}") from exc


def _load_pairs(dataset: Dataset, count: int, progress: Progress) -> list[Pair]:
    ids = list(dataset.pair_ids())
    if len(ids) < count:
        raise ConfigError(f"train: dataset {dataset.name!r} has {len(ids)} pairs, {count} are needed")
    pairs = []
    for k, pair_id in enumerate(ids[:count]):
        pairs.append(dataset.load(pair_id))
        progress("loading pairs", k + 1, count, math.nan)
    return pairs


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def _batches(n: int, size: int, order: np.ndarray) -> list[np.ndarray]:
    return [order[k : k + size] for k in range(0, n, size)]


def resume_command(spec: TrainSpec) -> str:
    """The command that continues this training (its own command line with ``--resume``)."""
    command = spec.command or shlex.join(["regbench", "train", spec.registrar, "--out", str(spec.out)])
    return command if "--resume" in shlex.split(command) else f"{command} --resume"


def train(spec: TrainSpec, progress: Progress = _noop) -> TrainOutcome:
    """Train ``spec.registrar`` and write the best checkpoint, its card and loss curve (see module doc).

    The first Ctrl-C stops at the next batch: the epoch in progress is dropped, the checkpoint and card
    of the last finished epoch (epoch 0, the untrained network, at the least) stay as they are, and
    :class:`~regbench.harness.session.RunInterrupted` carries the ``--resume`` command.
    """
    _check_spec(spec)
    stop = threading.Event()
    previous_handler = catch_sigint(stop, resume_command(spec))

    def checked(stage: str, done: int, total: int, loss: float) -> None:
        if stop.is_set():  # every batch and loaded pair reports here: the place to stop between them
            raise KeyboardInterrupt
        progress(stage, done, total, loss)

    try:
        return _train(spec, checked)
    except KeyboardInterrupt:
        card = card_path(Path(spec.out))
        if not card.is_file():
            raise RunInterrupted(
                Path(spec.out),
                spec.command or resume_command(spec).removesuffix(" --resume"),
                message="interrupted before the first epoch was written: there is nothing to resume",
            ) from None
        epoch = json.loads(card.read_text()).get("epochs")
        raise RunInterrupted(
            Path(spec.out),
            resume_command(spec),
            message=f"interrupted: the checkpoint and card of epoch {epoch} are {spec.out} and {card}",
        ) from None
    finally:
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)


def _train(spec: TrainSpec, progress: Progress) -> TrainOutcome:
    import torch

    from regbench.torchops import Adam

    out = Path(spec.out)
    previous = previous_card(out) if spec.resume else None
    registrar, params = _build(spec, from_checkpoint=spec.resume)
    defaults = registrar.training_defaults
    epochs = spec.epochs if spec.epochs is not None else defaults.epochs
    batch_size = spec.batch_size or defaults.batch_size
    lr = spec.lr if spec.lr is not None else defaults.lr
    weight_decay = spec.weight_decay if spec.weight_decay is not None else defaults.weight_decay
    train_pert = PerturbationSpec.parse(spec.perturbation or defaults.perturbation)
    # Validation: the flag, else the registrar's own validation set (comparable across trainings).
    val_text = (
        spec.val_perturbation or defaults.val_perturbation or spec.perturbation or defaults.perturbation
    )
    val_pert = PerturbationSpec.parse(val_text)
    registrar.setup(spec.device)
    torch.manual_seed(spec.seed)

    dataset = _open_dataset(spec)
    pairs = _load_pairs(dataset, spec.train_pairs + spec.val_pairs, progress)
    train_set, val_set = pairs[: spec.train_pairs], pairs[spec.train_pairs :]
    val_pairs = [val_pert.apply(p, job_rng(spec.seed, "val", i)) for i, p in enumerate(val_set)]

    module = registrar.training_module()
    trainable = [p for p in module.parameters() if p.requires_grad]
    # torch.optim.Adam's update without the seconds its first construction spends importing torch._dynamo
    optimiser = Adam([(trainable, lr)], weight_decay=weight_decay)

    history: list[EpochStats] = [EpochStats(**h) for h in (previous or {}).get("history", [])]
    start_epoch = len(history)
    best = (previous or {}).get("best", {"epoch": None, "val_loss": math.inf, "val_pose_error": math.inf})
    wall_before = float((previous or {}).get("wall_seconds", 0.0))
    sessions = list((previous or {}).get("sessions", []))
    split = validation_split(spec, dataset, val_pert, params, batch_size, registrar)
    started = time.perf_counter()
    stopped_early = None
    remeasured: dict[str, Any] = {}

    if start_epoch == 0:  # the untrained network's validation numbers: epoch 0 of the curves
        val_loss, val_pose, extras = _validate(registrar, val_pairs, batch_size, spec.seed, progress)
        history.append(EpochStats(0, math.nan, val_loss, val_pose, 0.0, extras))
        start_epoch = 1
    elif previous is not None and previous.get("validation_split") != split:
        # Numbers from another split are not comparable: measure the checkpoint being resumed and the
        # untrained network (the @random control, same seed) again on this one.
        val_loss, val_pose, extras = _validate(registrar, val_pairs, batch_size, spec.seed, progress)
        best = {"epoch": best.get("epoch"), "val_loss": val_loss, "val_pose_error": val_pose}
        control, _ = _build(spec, from_checkpoint=False)
        control.setup(spec.device)
        u_loss, u_pose, u_extras = _validate(control, val_pairs, batch_size, spec.seed, progress)
        del control
        remeasured = {
            "new_validation_split": True,
            "resumed_checkpoint": {"val_loss": val_loss, "val_pose_error": val_pose, "extras": extras},
            "untrained": {"val_loss": u_loss, "val_pose_error": u_pose, "extras": u_extras},
        }

    writer = CardWriter(
        spec,
        registrar,
        params,
        dataset,
        epochs,
        batch_size,
        lr,
        weight_decay,
        train_pert,
        val_pert,
        out,
        sessions,
        wall_before,
        start_epoch,
        started,
        split,
        remeasured,
    )
    card: dict[str, Any] | None = None
    if len(history) == 1 and previous is None:
        # Epoch 0 (the untrained network) is a finished epoch too: an interrupted first epoch resumes here.
        registrar.save_weights(out, card={"epoch": 0, "registrar": registrar.name})
        card = writer.write(history, best, plot=False)  # a curve of one point: drawn with the next epoch
    for epoch in range(start_epoch, epochs + 1):
        t0 = time.perf_counter()
        order = job_rng(spec.seed, "order", epoch).permutation(len(train_set))
        losses: list[float] = []
        # A lone last pair would make a train-mode BatchNorm over the batch undefined: it waits an epoch.
        batches = [b for b in _batches(len(train_set), batch_size, order) if len(b) > 1] or [order]
        for b, idx in enumerate(batches):
            chosen = [train_pert.apply(train_set[i], job_rng(spec.seed, "train", epoch, int(i))) for i in idx]
            batch = registrar.training_batch(chosen, job_rng(spec.seed, "resample", epoch, b))
            module.train()
            terms = registrar.training_loss(batch, train=True)
            optimiser.zero_grad()
            terms["loss"].backward()
            optimiser.step()
            losses.append(float(terms["loss"].detach()))
            progress(f"epoch {epoch}/{epochs}", b + 1, len(batches), losses[-1])
        val_loss, val_pose, extras = _validate(registrar, val_pairs, batch_size, spec.seed, progress)
        stats = EpochStats(epoch, _mean(losses), val_loss, val_pose, time.perf_counter() - t0, extras)
        history.append(stats)
        if (val_pose if spec.select == "pose_error" else val_loss) < best[f"val_{spec.select}"]:
            best = {"epoch": epoch, "val_loss": val_loss, "val_pose_error": val_pose}
            registrar.save_weights(out, card={"epoch": epoch, "registrar": registrar.name})
        elif not out.is_file():
            registrar.save_weights(out, card={"epoch": epoch, "registrar": registrar.name})
        # The card is rewritten after every epoch, so a stopped session leaves a consistent, resumable pair.
        card = writer.write(history, best)
        elapsed = time.perf_counter() - started
        if spec.max_minutes is not None and elapsed > 60 * spec.max_minutes and epoch < epochs:
            stopped_early = f"max-minutes {spec.max_minutes:g} reached after epoch {epoch}"
            break
    if card is None:  # no epoch ran (the target was already reached): the card of what is there
        if not out.is_file():
            registrar.save_weights(out, card={"epoch": history[-1].epoch, "registrar": registrar.name})
        card = writer.write(history, best)
    return TrainOutcome(
        card=card, checkpoint=out, finished=history[-1].epoch >= epochs, stopped_early=stopped_early
    )


def _validate(
    registrar: Registrar, pairs: list[Pair], batch_size: int, seed: int, progress: Progress
) -> tuple[float, float, dict[str, float]]:
    """Mean validation loss and pose error (per pair), with the registrar's own extra terms.

    The mean pose error is carried by the few pairs where the IC loop diverges, so when the registrar
    gives per-pair errors the extras also hold their median (``pose_error_median``) and the share of
    pairs under ``CONVERGED_POSE_ERROR`` (``converged``).
    """
    import torch

    module = registrar.training_module()
    module.eval()
    sums: dict[str, float] = {}
    per_pair: list[float] = []
    batches = _batches(len(pairs), batch_size, np.arange(len(pairs)))
    with torch.no_grad():
        for b, idx in enumerate(batches):
            batch = registrar.training_batch([pairs[i] for i in idx], job_rng(seed, "val-resample", b))
            terms = dict(registrar.training_loss(batch, train=False))
            errors = terms.pop("pose_errors", None)
            if errors is not None:
                per_pair += [float(e) for e in errors.reshape(-1)]
            for key, value in terms.items():
                sums[key] = sums.get(key, 0.0) + float(value) * len(idx)
            progress("validation", b + 1, len(batches), float(terms["loss"]))
    means = {k: v / len(pairs) for k, v in sums.items()}
    extras = {k: v for k, v in means.items() if k not in ("loss", "pose_error")}
    if per_pair:
        extras["pose_error_median"] = float(np.median(per_pair))
        extras["converged"] = float(np.mean(np.asarray(per_pair) < CONVERGED_POSE_ERROR))
    return means["loss"], means["pose_error"], extras
