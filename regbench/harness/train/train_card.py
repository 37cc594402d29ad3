"""The training card: what ``regbench train`` writes beside every checkpoint, and how it is read back.

``NAME.card.json`` holds the command of every session, the data (dataset, version, options, seed, the
two splits and their perturbations), the optimiser, the per-epoch history, the untrained network's and
the best epoch's validation numbers, the checkpoint's sha256 and size; ``NAME.loss.png`` the curves.
It is rewritten after every epoch (atomically), so a stopped training always leaves a consistent card;
what a resume continues from is the training state beside it (:mod:`regbench.harness.train.train_state`).
"""

from __future__ import annotations

import json
import platform
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from regbench.dataset import Dataset, file_sha256
from regbench.errors import ConfigError
from regbench.harness.run.provenance import cpu_model
from regbench.harness.train.train_state import atomic_write
from regbench.perturb import PerturbationSpec
from regbench.registrar import Registrar


class TrainSettings(Protocol):
    """What a card records of a training's settings (:class:`regbench.harness.train.train.TrainSpec` has it;
    named here so that the card module does not import the training module that imports it)."""

    command: str
    train_pairs: int
    val_pairs: int
    seed: int
    dataset_options: dict[str, Any]
    select: str
    device: str


CARD_VERSION = 1
#: ‖G·igt − I‖²_F below this counts a validation pair as converged: a pure rotation error θ gives
#: 4(1 − cos θ) ≈ 2θ², so 0.01 is about 4°; a translation error of 0.1 (normalised units) alone gives 0.01.
CONVERGED_POSE_ERROR = 0.01


@dataclass
class EpochStats:
    """One line of the history: mean losses of an epoch (``val_*`` on the validation split)."""

    epoch: int
    train_loss: float
    val_loss: float
    val_pose_error: float
    seconds: float
    extras: dict[str, float] = field(default_factory=dict)


def previous_card(out: Path) -> dict[str, Any]:
    path = card_path(out)
    if not path.is_file():
        raise ConfigError(f"train --resume: {path} is missing, so the training cannot be continued")
    try:
        card = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"train --resume: {path} is corrupt: not valid JSON ({exc})") from exc
    if not isinstance(card, dict) or not isinstance(card.get("history"), list):
        raise ConfigError(f"train --resume: {path} is corrupt: not a training card")
    return card


def card_path(checkpoint: Path) -> Path:
    return checkpoint.with_suffix(".card.json")


def write_card(checkpoint: Path, card: dict[str, Any]) -> None:
    """Write ``card`` beside ``checkpoint``: atomically, so a process killed while writing leaves the
    previous epoch's card, never half of one."""
    text = json.dumps(card, indent=2, allow_nan=True) + "\n"
    atomic_write(card_path(checkpoint), lambda tmp: tmp.write_text(text))


def curve_path(checkpoint: Path) -> Path:
    return checkpoint.with_suffix(".loss.png")


@dataclass
class CardWriter:
    """What a training card records that stays fixed during one ``train`` call; :meth:`build` adds the
    history, :meth:`write_card` and :meth:`write_curve` write the card (``.card.json``) and the loss
    curve (``.loss.png``) beside ``out``."""

    spec: TrainSettings
    registrar: Registrar
    params: dict[str, Any]
    dataset: Dataset
    epochs: int
    batch_size: int
    lr: float
    weight_decay: float
    train_pert: PerturbationSpec
    val_pert: PerturbationSpec
    out: Path
    sessions: list[dict[str, Any]]
    wall_before: float
    start_epoch: int
    started: float
    split: dict[str, Any]
    remeasured: dict[str, Any]

    def build(self, history: list[EpochStats], best: dict[str, Any]) -> dict[str, Any]:
        """The card of ``history`` (the checkpoint ``out`` must be written already: the card holds its
        sha256)."""
        seconds = time.perf_counter() - self.started
        this = {
            "command": self.spec.command,
            "epochs": [self.start_epoch, history[-1].epoch],
            "seconds": round(seconds, 1),
            **self.remeasured,
        }
        sessions = [*self.sessions, this]
        return self._card(history, best, self.wall_before + seconds, sessions)

    def write_curve(self, card: dict[str, Any]) -> None:
        """Draw ``card``'s loss curves to ``.loss.png`` (atomically, like every file of an epoch)."""
        from regbench.harness.report.plots import plot_training_curves

        history = [EpochStats(**h) for h in card["history"]]
        atomic_write(
            curve_path(self.out),
            lambda tmp: plot_training_curves(
                card["history"],
                tmp,
                title=f"regbench train {self.registrar.name}",
                best_epoch=card["best"].get("epoch"),
                splits=_validation_splits(history, card["sessions"]),
            ),
        )

    def write_card(self, card: dict[str, Any]) -> None:
        """Write ``card`` to ``.card.json`` (:func:`write_card`)."""
        write_card(self.out, card)

    def _card(
        self, history: list[EpochStats], best: dict[str, Any], wall: float, sessions: list[dict[str, Any]]
    ) -> dict[str, Any]:
        import torch

        last = history[-1]
        return {
            "card_version": CARD_VERSION,
            "registrar": self.registrar.name,
            "params": {k: v for k, v in self.params.items() if k not in ("weights", "weights_seed")},
            "architecture": self.registrar.architecture() if hasattr(self.registrar, "architecture") else {},
            "command": self.spec.command,
            "sessions": sessions,
            "generator": {
                "dataset": self.dataset.name,
                "version": self.dataset.version,
                "options": {
                    "pairs": self.spec.train_pairs + self.spec.val_pairs,
                    "seed": self.spec.seed,
                    **self.spec.dataset_options,
                },
                "seed": self.spec.seed,
                "train_pairs": self.spec.train_pairs,
                "val_pairs": self.spec.val_pairs,
                "perturbation": self.train_pert.canonical(),
                "val_perturbation": self.val_pert.canonical(),
            },
            "select": self.spec.select,
            "optimiser": {
                "name": "Adam",
                "lr": self.lr,
                "weight_decay": self.weight_decay,
                "batch_size": self.batch_size,
                "max_iter": self.registrar.training_defaults.max_iter,
            },
            "epochs": last.epoch,
            "epochs_target": self.epochs,
            "wall_seconds": round(wall, 1),
            "final": {
                "train_loss": last.train_loss,
                "val_loss": last.val_loss,
                "val_pose_error": last.val_pose_error,
            },
            # On the split in use: epoch 0, or the re-measurement of the last session that changed it.
            "untrained": _validation_splits(history, sessions)[-1]["untrained"],
            "validation_split": self.split,
            "best": best,
            "history": [asdict(h) for h in history],
            "checkpoint": self.out.name,
            "sha256": file_sha256(self.out),
            "size_bytes": self.out.stat().st_size,
            "device": self.spec.device,
            "torch": str(torch.__version__),  # a str subclass: the state holds plain values
            "python": platform.python_version(),
            "cpu": cpu_model(),  # a bit-for-bit rerun needs it too: Open3D's ray caster's floats depend on it
            **self._ground_truth(),
        }

    def _ground_truth(self) -> dict[str, str]:
        """For a registrar that trains without labels: what its pose error is (nothing otherwise, so the
        supervised registrars' cards are as they were)."""
        if self.registrar.training_defaults.ground_truth:
            return {}
        return {
            "ground_truth": (
                "monitoring only: val_pose_error and the gt_* extras compare the validation estimates "
                "with the pairs' T_gt; no loss, step or kept-epoch choice reads it"
            )
        }


def validation_split(
    spec: TrainSettings,
    dataset: Dataset,
    val_pert: PerturbationSpec,
    params: dict[str, Any],
    batch_size: int,
    registrar: Registrar,
) -> dict[str, Any]:
    """What the validation numbers depend on; two sessions whose values differ are not comparable."""
    return {
        "dataset": dataset.name,
        "version": dataset.version,
        "options": {"seed": spec.seed, **spec.dataset_options},
        "val_pairs": [spec.train_pairs, spec.train_pairs + spec.val_pairs],
        "val_perturbation": val_pert.canonical(),
        "params": {k: v for k, v in params.items() if k not in ("weights", "weights_seed")},
        "batch_size": batch_size,
        "max_iter": registrar.training_defaults.max_iter,
    }


def _validation_splits(history: list[EpochStats], sessions: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each validation split the history used: its first epoch, the untrained network's numbers on it and
    (after the first) the resumed checkpoint's re-measurement."""
    splits: list[dict[str, Any]] = [
        {
            "first_epoch": 0,
            "untrained": {
                "val_loss": history[0].val_loss,
                "val_pose_error": history[0].val_pose_error,
                "extras": history[0].extras,
            },
            "resumed_checkpoint": None,
        }
    ]
    for session in sessions:
        if session.get("new_validation_split"):
            splits.append(
                {
                    "first_epoch": int(session["epochs"][0]),
                    "untrained": session["untrained"],
                    "resumed_checkpoint": session["resumed_checkpoint"],
                }
            )
    return splits
