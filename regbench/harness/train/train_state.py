"""The training state: what ``regbench train --resume`` continues from, kept apart from the best weights.

``NAME.train-state.pt`` beside the checkpoint ``NAME.pt`` holds the last finished epoch exactly:

* the training module's full ``state_dict`` at its own precision (BatchNorm statistics included; the
  checkpoint holds the *best* epoch, and FMR stores its decoder there in float16);
* Adam's step count and both moments;
* the global random generators: torch (CPU, and CUDA once it is initialised), numpy's legacy global
  generator and python's ``random``;
* the card of that epoch (history, best so far, sessions, wall time, validation split): a resume reads
  it from here, so state and card can never disagree.

The data streams need no saving: every training perturbation, batch order and resampling is drawn from
``job_rng(seed, stage, epoch, index)``, a function of the seed and the epoch, and the pairs themselves are
generated from the seed, so epoch k + 1 of a resumed session draws exactly what an uninterrupted one
draws. There is no learning-rate schedule.

Every file of an epoch is written under a temporary name (:func:`temp_path`) and moved into place with
``os.replace``, so a process killed during a save leaves the previous version whole. The order is: best
weights, curve, state, card. The state is the commit point: a kill after it resumes at the next epoch,
even if the card still shows the one before (the resume rewrites it).
"""

from __future__ import annotations

import os
import random
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regbench.errors import ConfigError

STATE_FORMAT = "regbench-train-state"
STATE_VERSION = 1


@dataclass
class TrainState:
    """One finished epoch, as :func:`save_state` wrote it."""

    epoch: int
    module: dict[str, Any]  # the training module's state_dict (CPU tensors)
    optimiser: dict[str, Any]  # regbench.torchops.Adam.state_dict()
    rng: dict[str, Any]  # rng_states()
    card: dict[str, Any]  # the card of this epoch


def state_path(checkpoint: Path) -> Path:
    """``NAME.train-state.pt`` beside the checkpoint ``NAME.pt``."""
    return checkpoint.with_suffix(".train-state.pt")


def temp_path(path: Path) -> Path:
    """Where ``path`` is written before ``os.replace`` moves it into place: ``STEM.tmp.SUFFIX`` (the
    suffix kept, as matplotlib picks the format by it)."""
    return path.with_name(f"{path.stem}.tmp{path.suffix}")


def atomic_write(path: Path, write: Callable[[Path], object]) -> None:
    """``write(tmp)``, then move ``tmp`` onto ``path``: ``path`` is always either the old or the new file.

    This protects against the process being killed (the page cache survives it), not against a power
    cut (no fsync: that would cost a training seconds per epoch on a slow disk)."""
    tmp = temp_path(path)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def remove_temps(paths: list[Path]) -> None:
    """Delete the temporary files a killed save left behind for ``paths``."""
    for path in paths:
        temp_path(path).unlink(missing_ok=True)


def rng_states() -> dict[str, Any]:
    """The global generators a training may draw from (torch CPU/CUDA, numpy, python), as plain values."""
    import torch

    name, key, pos, has_gauss, gauss = np.random.get_state(legacy=True)
    states: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [name, torch.from_numpy(np.asarray(key, dtype=np.int64)), int(pos), int(has_gauss), gauss],
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        states["cuda"] = [s.cpu() for s in torch.cuda.get_rng_state_all()]
    return states


def set_rng_states(states: dict[str, Any]) -> None:
    """Put the generators back where :func:`rng_states` found them."""
    import torch

    torch.set_rng_state(states["torch"])
    name, key, pos, has_gauss, gauss = states["numpy"]
    np.random.set_state((name, key.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = states["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in states and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(states["cuda"])


def save_state(path: Path, *, module: Any, optimiser: Any, card: dict[str, Any]) -> None:
    """Write the state of the epoch ``card`` describes (atomically; see the module doc).

    Args:
        path: the state file (:func:`state_path`).
        module: the training module (``torch.nn.Module``); its state_dict is saved on the CPU.
        optimiser: a :class:`regbench.torchops.Adam`.
        card: the card of the finished epoch (``card["epochs"]`` is its number).
    """
    import torch

    payload = {
        "format": STATE_FORMAT,
        "format_version": STATE_VERSION,
        "epoch": int(card["epochs"]),
        "module": {k: v.detach().cpu() for k, v in module.state_dict().items()},
        "optimiser": optimiser.state_dict(),
        "rng": rng_states(),
        "card": card,
    }
    atomic_write(path, lambda tmp: torch.save(payload, tmp))


def load_state(path: Path) -> TrainState:
    """Read :func:`save_state`'s file; a one-line ConfigError naming it when it is not one."""
    import torch

    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated zip, a foreign pickle: say which file, not torch's traceback
        raise ConfigError(f"train --resume: {path} is corrupt: {_reason(exc)}") from exc
    if not isinstance(payload, dict) or payload.get("format") != STATE_FORMAT:
        raise ConfigError(f"train --resume: {path} is corrupt: not a regbench training state")
    if payload.get("format_version") != STATE_VERSION:
        raise ConfigError(
            f"train --resume: {path} has training-state version {payload.get('format_version')!r}; "
            f"this regbench reads version {STATE_VERSION}"
        )
    missing = [k for k in ("epoch", "module", "optimiser", "rng", "card") if k not in payload]
    card = payload.get("card")
    if missing or not isinstance(card, dict) or not isinstance(card.get("history"), list):
        raise ConfigError(f"train --resume: {path} is corrupt: missing {', '.join(missing) or 'its card'}")
    return TrainState(
        epoch=int(payload["epoch"]),
        module=payload["module"],
        optimiser=payload["optimiser"],
        rng=payload["rng"],
        card=card,
    )


def _reason(exc: BaseException) -> str:
    """One line of torch's (often many-line) load error: the unpickler's own line when there is one."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    named = [line for line in lines if "Unpickler error" in line]
    return (named or lines or [type(exc).__name__])[0]
