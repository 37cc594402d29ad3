"""``regbench train`` killed and resumed equals the uninterrupted training: losses, weights and card.

One tiny FMR training (the learned registrar whose best checkpoint is lossy: its decoder is stored in
float16) runs uninterrupted as the reference. Then, per signal (SIGKILL, SIGINT, SIGTERM), one training is
stopped at three moments a seeded RNG places (during an epoch, right after an epoch's save, during a save)
and resumed each time (with the printed command where there is one), and its card, best checkpoint and
last-epoch state must equal the reference's. What may differ: the card's timings (``wall_seconds``, each
epoch's ``seconds``), its ``sessions`` (one entry per session, contiguous) and ``command`` (the last one,
with ``--resume``). One thread, so the arithmetic is the same in every process.
"""

from __future__ import annotations

import itertools
import json
import os
import random
import shlex
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from .conftest import regbench_argv

EPOCHS = 5
ARGS = (
    "train", "fmr", "--out", "net.pt", "--epochs", str(EPOCHS), "--threads", "1", "--quiet",
    "--train-pairs", "8", "--val-pairs", "2", "--batch-size", "2",
    "--param", "num_points=64", "--option", "points=256", "--seed", "3",
)  # fmt: skip
#: What a resumed training's card may legitimately differ in (the rest must be equal).
SESSION_FIELDS = ("command", "sessions", "wall_seconds")
WAIT = 120.0  # seconds: a generous bound for one event on a busy machine (never reached when it works)


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["COLUMNS"] = "200"
    return env


def _comparable(card: dict[str, Any]) -> dict[str, Any]:
    """The card without what a resumed training legitimately changes (timings, session entries)."""
    kept = {k: v for k, v in card.items() if k not in SESSION_FIELDS}
    kept["history"] = [{k: v for k, v in h.items() if k != "seconds"} for h in card["history"]]
    # Epoch 0's train loss is NaN, and NaN != NaN: compare it as the text JSON writes.
    return json.loads(json.dumps(kept), parse_constant=str)


def _card_epoch(folder: Path) -> tuple[int, int] | None:
    """(epoch, mtime_ns) of the card in ``folder``, None when there is none yet."""
    path = folder / "net.card.json"
    try:
        stat = path.stat()
        return int(json.loads(path.read_text())["epochs"]), stat.st_mtime_ns
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return None


def _temps(folder: Path, newer_than: int = 0) -> list[str]:
    """Temporary files of a save in progress (``STEM.tmp.SUFFIX``, or the old ``.json.tmp``)."""
    found = []
    with os.scandir(folder) as entries:
        for entry in entries:
            if ".tmp" in entry.name:
                try:
                    if entry.stat().st_mtime_ns > newer_than:
                        found.append(entry.name)
                except FileNotFoundError:  # replaced between the listing and the stat
                    continue
    return found


def _until(condition: Any, proc: subprocess.Popen, what: str, *, pause: float = 0.002) -> Any:
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        if proc.poll() is not None:
            return None  # the process ended first (finished): no moment to hit
        if pause:
            time.sleep(pause)
    raise AssertionError(f"timed out waiting for {what}")


def _moments(sig: signal.Signals) -> list[tuple[str, int, float]]:
    """Three (kind, epoch, fraction) from a seeded RNG: each kind once, at increasing epochs < EPOCHS."""
    rng = random.Random(f"train-resume-{sig.name}")
    kinds = ["epoch", "after-save", "in-save"]
    rng.shuffle(kinds)
    epochs = sorted(rng.sample(range(EPOCHS - 1), 3))
    return [(kind, k, rng.uniform(0.1, 0.9)) for kind, k in zip(kinds, epochs, strict=True)]


def _load_state(path: Path) -> dict[str, Any]:
    import torch

    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    folder = tmp_path_factory.mktemp("reference")
    res = subprocess.run(regbench_argv(*ARGS), cwd=folder, env=_env(), capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    card = json.loads((folder / "net.card.json").read_text())
    seconds = [h["seconds"] for h in card["history"][1:]]
    return {
        "card": card,
        "weights": (folder / "net.pt").read_bytes(),
        "state": _load_state(state) if (state := folder / "net.train-state.pt").is_file() else None,
        "epoch_seconds": sum(seconds) / len(seconds),
    }


def _signal_at(
    proc: subprocess.Popen, folder: Path, moment: tuple[str, int, float], sig: signal.Signals, t_epoch: float
) -> int | None:
    """Send ``sig`` at ``moment``; returns the epoch whose save is known to be complete or in progress
    then (None when the process finished first)."""
    kind, k, fraction = moment
    started = time.time_ns()
    if kind == "in-save":
        # Once the card is at k - 1 (from any session), catch this process's next save while it writes.
        before = _until(lambda: (_card_epoch(folder) or (-1, 0))[0] >= k - 1 or None, proc, "card")
        at = (_card_epoch(folder) or (-1, 0))[0]
        if before is None or not _until(lambda: _temps(folder, started), proc, "a save", pause=0.0005):
            return None
        proc.send_signal(sig)
        return at + 1  # the save in progress: of the epoch after the card's
    seen = _until(
        lambda: (c := _card_epoch(folder)) is not None and c[0] >= k and c[1] > started and c, proc, "card"
    )
    if seen is None:
        return None
    if kind == "epoch":
        time.sleep(fraction * t_epoch)
    proc.send_signal(sig)
    return seen[0]


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
def test_training_stopped_at_seeded_moments_resumes_to_the_uninterrupted_result(
    sig: signal.Signals, reference: dict[str, Any], tmp_path: Path
) -> None:
    ref = reference["card"]
    command: list[str] = list(ARGS)
    log: list[str] = []
    for moment in _moments(sig):
        proc = subprocess.Popen(
            regbench_argv(*command), cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        try:
            saved_then = _signal_at(proc, tmp_path, moment, sig, reference["epoch_seconds"])
            _, err = proc.communicate(timeout=WAIT)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        stderr = err.decode()
        card = json.loads((tmp_path / "net.card.json").read_text())
        state = tmp_path / "net.train-state.pt"
        log.append(f"{moment} -> rc {proc.returncode}, card at epoch {card['epochs']}")
        if proc.returncode == 0:  # it finished before the moment came: nothing left to stop
            assert card["epochs"] == EPOCHS, log
            break
        if sig == signal.SIGKILL:
            assert proc.returncode == -signal.SIGKILL, (log, stderr)
            if moment[0] == "in-save":  # the kill landed inside a save: its temporary file is left
                assert _temps(tmp_path), (log, "the kill missed the save")
            command = [*ARGS, "--resume"]
        else:  # like Ctrl-C, for SIGTERM too: exit 130, the epoch saved, and the command that continues
            assert proc.returncode == 130, (log, stderr)
            assert f"epoch {card['epochs']} " in stderr, stderr  # names the last finished epoch
            (line,) = [x for x in stderr.splitlines() if x.startswith("continue with: ")]
            command = shlex.split(line.removeprefix("continue with: "))[1:]
            assert command == [*ARGS, "--resume"], line
        # At most the epoch in progress is lost, and what is on disk is the reference's, epoch by epoch.
        assert saved_then is not None
        lost_at_most = 1 if sig == signal.SIGKILL and moment[0] == "in-save" else 0
        assert card["epochs"] >= saved_then - lost_at_most, log
        assert _comparable(card)["history"] == _comparable(ref)["history"][: card["epochs"] + 1], log
        if state.is_file():  # (required at the end) written before the card: never behind it
            assert _load_state(state)["epoch"] in (card["epochs"], card["epochs"] + 1), log

    res = subprocess.run(regbench_argv(*command), cwd=tmp_path, env=_env(), capture_output=True, text=True)
    assert res.returncode == 0, (log, res.stderr)
    card = json.loads((tmp_path / "net.card.json").read_text())
    assert _comparable(card) == _comparable(ref), log
    assert (tmp_path / "net.pt").read_bytes() == reference["weights"], log  # the best epoch's, bit for bit
    state, want = _load_state(tmp_path / "net.train-state.pt"), reference["state"]
    assert state["epoch"] == want["epoch"] == EPOCHS
    assert state["module"].keys() == want["module"].keys()
    for key, value in want["module"].items():  # the last epoch's full weights, bit for bit
        assert state["module"][key].dtype == value.dtype and state["module"][key].equal(value), key
    assert state["optimiser"]["steps"] == want["optimiser"]["steps"]
    for mine, theirs in zip(
        state["optimiser"]["m"] + state["optimiser"]["v"],
        want["optimiser"]["m"] + want["optimiser"]["v"],
        strict=True,
    ):
        assert mine.equal(theirs)
    # The sessions chain: each starts after the last epoch the one before it saved, the last ends at EPOCHS.
    spans = [s["epochs"] for s in card["sessions"]]
    assert len(spans) >= 2 and spans[0][0] == 1 and spans[-1][1] == EPOCHS, spans
    assert all(b[0] == a[1] + 1 for a, b in itertools.pairwise(spans)), spans
    assert not _temps(tmp_path), "a resumed training removes what a killed save left"
