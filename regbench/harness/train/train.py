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
* Resume: every finished epoch also writes the training state (``NAME.train-state.pt``,
  :mod:`regbench.harness.train.train_state`): the last epoch's full weights, Adam's moments, the global random
  generators and the card. ``resume=True`` continues from it, so a resumed training takes exactly the
  steps an uninterrupted one takes (the same losses, and at one thread the same weights bit for bit);
  only the card's timings and its session list differ. A checkpoint from before the state existed
  resumes from its best weights with fresh optimiser moments (with a warning). ``max_minutes`` stops at
  the first epoch end past the budget, so a long training is a chain of short sessions. A resumed
  session may change the training perturbation or the learning rate freely; if it changes what the
  validation numbers measure (the split, its perturbation, the params, the batch size), the resumed
  weights, the kept best checkpoint and the untrained network are first measured again on the new
  split, so that "best" and "untrained" always refer to the split in use; the session's entry in the
  card records the re-measurements, and the curve marks the change.
* Stopping: the first SIGINT (Ctrl-C) or SIGTERM (a scheduler) stops at the next batch, drops the epoch
  in progress and raises :class:`~regbench.harness.run.session.RunInterrupted` with the ``--resume``
  command (exit 130); a second one ends the process at once. SIGKILL loses the epoch in progress only:
  every file is replaced atomically.
"""

from __future__ import annotations

import json
import logging
import math
import random
import shlex
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from regbench.dataset import Dataset
from regbench.errors import ConfigError
from regbench.harness.run.session import RunInterrupted
from regbench.harness.spec.registry import dataset_class
from regbench.harness.spec.specs import resolve
from regbench.harness.train.train_card import (
    CONVERGED_POSE_ERROR,
    CardWriter,
    EpochStats,
    card_path,
    curve_path,
    previous_card,
    validation_split,
    write_card,
)
from regbench.harness.train.train_state import (
    TrainState,
    atomic_write,
    load_state,
    remove_temps,
    save_state,
    set_rng_states,
    state_path,
)
from regbench.perturb import PerturbationSpec, job_rng
from regbench.registrar import Registrar
from regbench.types import Pair

__all__ = ["TrainOutcome", "TrainSpec", "card_path", "curve_path", "state_path", "train"]

log = logging.getLogger("regbench")


@dataclass
class TrainSpec:
    """Everything one training needs; the card records all of it.

    Attributes:
        registrar: a registrar label (``NAME`` or ``NAME@PRESET``); it must be ``trainable``.
        params: params set on it (e.g. ``{"num_points": 512}``).
        out: the checkpoint to write (and, with ``resume``, to continue from).
        dataset: dataset name (default: the registrar's ``training_defaults.dataset``, e.g. ``synthetic``);
            ``dataset_options`` its options (e.g. families, points; merged over the registrar's defaults
            when the dataset is its default one).
        train_pairs, val_pairs: sizes of the two splits (default: the registrar's).
        epochs: total epochs (a resumed run continues up to this count).
        batch_size, lr, weight_decay: default to the registrar's ``training_defaults``.
        perturbation: spec of the training perturbation (default: the registrar's).
        val_perturbation: spec of the validation perturbation (default: the registrar's validation spec,
            else the training one).
        seed: data seed (perturbations, order, resampling) and the random init (``weights_seed``).
        device: torch device.
        max_minutes: stop at the first epoch end after this much wall time in this call.
        select: what picks the best epoch: ``pose_error`` (validation mean ‖G·igt − I‖²_F, the default
            of the supervised registrars: comparable across networks and losses) or ``loss`` (the
            registrar's own validation loss; the default, and the only choice, of a registrar that trains
            without ground truth).
        quick: the registrar's quick profile (``training_defaults.quick``) for every field left unset.
        command: the command line, recorded in the card.
    """

    registrar: str
    out: Path
    params: dict[str, Any] = field(default_factory=dict)
    dataset: str | None = None
    dataset_options: dict[str, Any] = field(default_factory=dict)
    train_pairs: int | None = None
    val_pairs: int | None = None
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
    select: str | None = None
    quick: bool = False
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


def _trainable_class(label: str) -> type[Registrar]:
    """The one registrar class ``label`` names; a ConfigError for a chain or an untrainable one."""
    rspec = resolve(label)
    if len(rspec.steps) != 1:
        raise ConfigError(f"train: {label!r} is a chain; train one registrar at a time")
    step = rspec.steps[0]
    if not getattr(step.cls, "trainable", False):
        raise ConfigError(
            f"train: {step.name!r} is not trainable",
            hint="trainable: the registrars of kind 'learned', and og-upcr (its learned backbone)",
        )
    return step.cls


def resolve_spec(spec: TrainSpec) -> TrainSpec:
    """``spec`` with every unset field filled in from the registrar's ``training_defaults`` (its quick
    profile first, with ``quick``); a ConfigError when the combination cannot train."""
    cls = _trainable_class(spec.registrar)
    defaults = cls.training_defaults
    fields: dict[str, Any] = {}
    params, options = dict(spec.params), dict(spec.dataset_options)
    dataset = spec.dataset or defaults.dataset
    if dataset == defaults.dataset:  # the registrar's options belong to its own dataset only
        options = {**defaults.dataset_options, **options}
    if spec.quick:
        if not defaults.quick:
            raise ConfigError(f"train --quick: {cls.name!r} has no quick profile; give the sizes instead")
        quick = dict(defaults.quick)
        params = {**quick.pop("params", {}), **params}
        quick_options = quick.pop("dataset_options", {})
        if dataset == defaults.dataset:
            options = {**options, **quick_options, **spec.dataset_options}
        fields = {k: v for k, v in quick.items() if getattr(spec, k) is None}
    resolved = replace(spec, **fields)
    select = resolved.select or defaults.select
    if select == "pose_error" and not defaults.ground_truth:
        raise ConfigError(
            f"train: {cls.name} trains without ground truth, so --select pose_error (the kept epoch "
            "picked by the GT pose error) is refused",
            hint="use --select loss (the default); the pose error is reported for monitoring only",
        )
    return replace(
        resolved,
        dataset=dataset,
        dataset_options=options,
        params=params,
        train_pairs=resolved.train_pairs if resolved.train_pairs is not None else defaults.train_pairs,
        val_pairs=resolved.val_pairs if resolved.val_pairs is not None else defaults.val_pairs,
        select=select,
    )


def _build(spec: TrainSpec, *, from_checkpoint: bool) -> tuple[Registrar, dict[str, Any]]:
    rspec = resolve(spec.registrar)
    _trainable_class(spec.registrar)
    step = rspec.steps[0]
    for key, value in step.cls.training_defaults.params.items():  # e.g. og-upcr's learned backbone
        rspec.set_param(key, value)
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


def _load_pairs(dataset: Dataset, count: int, progress: Progress, rgbd_for: str | None) -> list[Pair]:
    """The first ``count`` pairs; with ``rgbd_for`` (a registrar that trains on RGB-D frames) each must
    carry its frames, checked as it loads, so a dataset of clouds fails at its first pair."""
    ids = list(dataset.pair_ids())
    if len(ids) < count:
        raise ConfigError(f"train: dataset {dataset.name!r} has {len(ids)} pairs, {count} are needed")
    pairs = []
    for k, pair_id in enumerate(ids[:count]):
        pair = dataset.load(pair_id)
        if rgbd_for is not None and not pair.has_rgbd:
            raise ConfigError(
                f"train {rgbd_for}: dataset {dataset.name!r} has no RGB-D frames (pair {pair_id!r}), and "
                f"{rgbd_for} trains on RGB-D view pairs",
                hint="use --dataset rgbd-rooms, or --dataset rgbd:FOLDER (or a pair list .csv/.toml)",
            )
        pairs.append(pair)
        progress("loading pairs", k + 1, count, math.nan)
    return pairs


def _require_frames(pairs: list[Pair], registrar: Registrar, what: str) -> None:
    """A registrar that trains on RGB-D frames refuses a perturbation that drops them (noise, crops…)."""
    if registrar.info.needs_rgbd and not all(p.has_rgbd for p in pairs):
        raise ConfigError(
            f"train {registrar.name}: the {what} drops the pairs' RGB-D frames (only rigid motions keep "
            "them)",
            hint="give an empty perturbation or rotate/translate only",
        )


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def _batches(n: int, size: int, order: np.ndarray) -> list[np.ndarray]:
    return [order[k : k + size] for k in range(0, n, size)]


def resume_command(spec: TrainSpec) -> str:
    """The command that continues this training (its own command line with ``--resume``)."""
    command = spec.command or shlex.join(["regbench", "train", spec.registrar, "--out", str(spec.out)])
    return command if "--resume" in shlex.split(command) else f"{command} --resume"


def train(spec: TrainSpec, progress: Progress = _noop) -> TrainOutcome:
    """Train ``spec.registrar`` and write the best checkpoint, its card, loss curve and the training state
    of the last finished epoch (see module doc).

    The first SIGINT or SIGTERM stops at the next batch: the epoch in progress is dropped, the files of
    the last finished epoch (epoch 0, the untrained network, at the least) stay as they are, and
    :class:`~regbench.harness.run.session.RunInterrupted` carries the ``--resume`` command.
    """
    spec = resolve_spec(spec)
    _check_spec(spec)
    stop = threading.Event()
    caught: dict[str, str] = {}
    restore = _catch_stop_signals(stop, caught, resume_command(spec))

    def checked(stage: str, done: int, total: int, loss: float) -> None:
        if stop.is_set():  # every batch and loaded pair reports here: the place to stop between them
            raise KeyboardInterrupt
        progress(stage, done, total, loss)

    try:
        return _train(spec, checked)
    except KeyboardInterrupt:
        raise _interrupted(spec, caught.get("signal", "interrupt")) from None
    finally:
        restore()


def _catch_stop_signals(stop: threading.Event, caught: dict[str, str], resume: str) -> Callable[[], None]:
    """Make the first SIGINT or SIGTERM set ``stop`` (and name itself in ``caught["signal"]``); a second
    ends the process at once, which loses nothing finished (every save is atomic). Returns what restores
    the previous handlers (off the main thread there are no signals to catch)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    signals = (signal.SIGINT, signal.SIGTERM)

    def handler(signum: int, frame: Any) -> None:
        name = "interrupt" if signum == signal.SIGINT else signal.Signals(signum).name
        caught.setdefault("signal", name)
        stop.set()
        for sig in signals:  # torch's native code cannot be interrupted safely: the second one kills
            signal.signal(sig, signal.SIG_DFL)
        log.warning(
            "%s: stopping at the next batch, dropping the epoch in progress (again to stop now; the last "
            "finished epoch is saved, continue with: %s)",
            name,
            resume,
        )

    previous = {sig: signal.signal(sig, handler) for sig in signals}

    def restore() -> None:
        for sig, old in previous.items():
            signal.signal(sig, old)

    return restore


def _interrupted(spec: TrainSpec, name: str) -> RunInterrupted:
    """What an interrupted training says: the last finished epoch and the command that continues it."""
    out = Path(spec.out)
    card = card_path(out)
    by = "" if name == "interrupt" else f" by {name}"
    if not card.is_file():
        return RunInterrupted(
            out,
            spec.command or resume_command(spec).removesuffix(" --resume"),
            message=f"interrupted{by} before the first epoch was written: there is nothing to resume",
        )
    epoch = json.loads(card.read_text()).get("epochs")
    return RunInterrupted(
        out,
        resume_command(spec),
        message=(
            f"interrupted{by}: epoch {epoch} is the last finished one; its training state is "
            f"{state_path(out)}, the best weights {out}, the card {card}"
        ),
    )


def _resumed_state(out: Path, registrar_name: str) -> TrainState:
    """The training state ``--resume`` continues from (its file exists), checked against the card."""
    path = state_path(out)
    state = load_state(path)
    if state.card.get("registrar") != registrar_name:
        raise ConfigError(
            f"train --resume: {path} is a training of {state.card.get('registrar')!r}, "
            f"not of {registrar_name!r}"
        )
    card = card_path(out)
    try:  # the state is what a resume reads; a lost or broken card is rewritten from it
        on_disk = previous_card(out).get("epochs")
    except ConfigError:
        on_disk = None
    # The state is written before the card, so the card is at most one epoch behind, never ahead.
    if isinstance(on_disk, int) and on_disk > state.epoch:
        raise ConfigError(
            f"train --resume: {card} is at epoch {on_disk} but {path} at epoch {state.epoch}: "
            "they are not from the same training"
        )
    if on_disk != state.epoch:  # killed between the two writes (or the card was lost): catch it up
        write_card(out, state.card)
    return state


def _restore_training(
    state: TrainState, module: Any, optimiser: Any, registrar: Registrar, path: Path
) -> None:
    """Put the last finished epoch's weights and Adam moments back (a ConfigError when they do not fit)."""
    try:
        module.load_state_dict(state.module)
        optimiser.load_state_dict(state.optimiser)
    except (RuntimeError, ValueError, KeyError) as exc:
        first = str(exc).strip().splitlines()[0]
        raise ConfigError(
            f"train --resume: {path} does not fit {registrar.name} with these params: {first}"
        ) from exc


def _seed_globals(seed: int) -> None:
    """Seed every global generator a registrar's training hooks might draw from (torch, numpy's legacy
    global, python's ``random``): a training is a function of its seed, and the state saves them all."""
    import torch

    torch.manual_seed(seed)
    np.random.seed(np.random.SeedSequence(seed).generate_state(4))
    random.seed(seed)


def _save_weights(registrar: Registrar, out: Path, epoch: int) -> None:
    """The registrar's weight file of ``epoch`` at ``out``, written atomically."""
    atomic_write(
        out, lambda tmp: registrar.save_weights(tmp, card={"epoch": epoch, "registrar": registrar.name})
    )


def _train(spec: TrainSpec, progress: Progress) -> TrainOutcome:
    from regbench.torchops import Adam

    out = Path(spec.out)
    remove_temps([out, card_path(out), curve_path(out), state_path(out)])  # what a killed save left
    has_state = spec.resume and state_path(out).is_file()
    previous = previous_card(out) if spec.resume and not has_state else None
    # With a state the weights come from it; without one (an old training) from the best checkpoint.
    registrar, params = _build(spec, from_checkpoint=spec.resume and not has_state)
    resumed = _resumed_state(out, registrar.name) if has_state else None
    if resumed is not None:
        previous = resumed.card
    elif spec.resume:
        log.warning(
            "train --resume: %s is missing (a training from an older regbench): continuing from the best "
            "weights in %s with fresh optimiser moments, not as an uninterrupted training would",
            state_path(out),
            out,
        )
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
    module = registrar.training_module()
    trainable = [p for p in module.parameters() if p.requires_grad]
    # torch.optim.Adam's update without the seconds its first construction spends importing torch._dynamo
    optimiser = Adam([(trainable, lr)], weight_decay=weight_decay)
    if resumed is not None:
        _restore_training(resumed, module, optimiser, registrar, state_path(out))
    _seed_globals(spec.seed)

    dataset = _open_dataset(spec)
    rgbd_for = registrar.name if registrar.info.needs_rgbd else None
    pairs = _load_pairs(dataset, spec.train_pairs + spec.val_pairs, progress, rgbd_for)
    train_set, val_set = pairs[: spec.train_pairs], pairs[spec.train_pairs :]
    val_pairs = [val_pert.apply(p, job_rng(spec.seed, "val", i)) for i, p in enumerate(val_set)]
    _require_frames(val_pairs, registrar, f"validation perturbation {val_pert.canonical()!r}")
    if registrar.info.needs_rgbd and train_set:  # before epoch 0: epoch 0's key is no training draw
        probe = train_pert.apply(train_set[0], job_rng(spec.seed, "train", 0, 0))
        _require_frames([probe], registrar, f"training perturbation {train_pert.canonical()!r}")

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
        # Numbers from another split are not comparable: measure the weights being resumed, the kept
        # best checkpoint and the untrained network (the @random control, same seed) again on this one.
        # (The weights resumed from an old training without a state are the best checkpoint's.)
        resumed_epoch = history[-1].epoch if resumed is not None else best.get("epoch")
        best, remeasured = _remeasure(spec, registrar, val_pairs, batch_size, best, resumed_epoch, progress)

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

    def commit(*, plot: bool = True) -> dict[str, Any]:
        """Write the card of ``history`` (and its curve) and the training state: the state before the
        card, so that the card is never ahead of what a resume continues from."""
        card = writer.build(history, best)
        if plot:
            writer.write_curve(card)
        save_state(state_path(out), module=module, optimiser=optimiser, card=card)
        writer.write_card(card)
        return card

    if resumed is not None:  # the generators where the last finished epoch left them
        set_rng_states(resumed.rng)
    card: dict[str, Any] | None = None
    if len(history) == 1 and previous is None:
        # Epoch 0 (the untrained network) is a finished epoch too: an interrupted first epoch resumes here.
        _save_weights(registrar, out, 0)
        card = commit(plot=False)  # a curve of one point: drawn with the next epoch
    for epoch in range(start_epoch, epochs + 1):
        t0 = time.perf_counter()
        order = job_rng(spec.seed, "order", epoch).permutation(len(train_set))
        losses: list[float] = []
        # A lone last pair would make a train-mode BatchNorm over the batch undefined: it waits an epoch.
        batches = [b for b in _batches(len(train_set), batch_size, order) if len(b) > 1] or [order]
        progress(f"epoch {epoch}/{epochs}", 0, len(batches), math.nan)  # a stop during the save lands here
        for b, idx in enumerate(batches):
            chosen = [train_pert.apply(train_set[i], job_rng(spec.seed, "train", epoch, int(i))) for i in idx]
            _require_frames(chosen, registrar, f"training perturbation {train_pert.canonical()!r}")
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
            _save_weights(registrar, out, epoch)
        elif not out.is_file():
            _save_weights(registrar, out, epoch)
        # Rewritten after every epoch, so a stopped session leaves a consistent, resumable set of files.
        card = commit()
        elapsed = time.perf_counter() - started
        if spec.max_minutes is not None and elapsed > 60 * spec.max_minutes and epoch < epochs:
            stopped_early = f"max-minutes {spec.max_minutes:g} reached after epoch {epoch}"
            break
    if card is None:  # no epoch ran (the target was already reached): the card of what is there
        if not out.is_file():
            _save_weights(registrar, out, history[-1].epoch)
        card = commit()
    return TrainOutcome(
        card=card, checkpoint=out, finished=history[-1].epoch >= epochs, stopped_early=stopped_early
    )


def _remeasure(
    spec: TrainSpec,
    registrar: Registrar,
    val_pairs: list[Pair],
    batch_size: int,
    best: dict[str, Any],
    resumed_epoch: int | None,
    progress: Progress,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The best so far and the session's re-measurements on a new validation split.

    ``registrar`` holds the weights being resumed (of ``resumed_epoch``); when the kept best checkpoint
    is another epoch's, it is measured too, and the better of the two on the new split is the best so far
    (written to ``spec.out`` when it is the resumed one)."""
    val_loss, val_pose, extras = _validate(registrar, val_pairs, batch_size, spec.seed, progress)
    resumed = {"epoch": resumed_epoch, "val_loss": val_loss, "val_pose_error": val_pose}
    out = Path(spec.out)
    new_best = resumed if best.get("epoch") is not None else {**resumed, "epoch": None}
    if best.get("epoch") not in (None, resumed_epoch) and out.is_file():
        kept, _ = _build(spec, from_checkpoint=True)
        kept.setup(spec.device)
        k_loss, k_pose, _ = _validate(kept, val_pairs, batch_size, spec.seed, progress)
        del kept
        kept_best = {"epoch": best["epoch"], "val_loss": k_loss, "val_pose_error": k_pose}
        key = f"val_{spec.select}"
        if kept_best[key] <= resumed[key]:
            new_best = kept_best
        else:
            _save_weights(registrar, out, int(resumed_epoch or 0))
    control, _ = _build(spec, from_checkpoint=False)
    control.setup(spec.device)
    u_loss, u_pose, u_extras = _validate(control, val_pairs, batch_size, spec.seed, progress)
    del control
    remeasured = {
        "new_validation_split": True,
        "resumed_checkpoint": {"val_loss": val_loss, "val_pose_error": val_pose, "extras": extras},
        "untrained": {"val_loss": u_loss, "val_pose_error": u_pose, "extras": u_extras},
    }
    return new_best, remeasured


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
