"""``regbench train`` end to end: checkpoint, card, curve, resume, and the weights used by ``run``."""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import pytest

from .conftest import RunCli, regbench_argv, run_dirs

TINY = (
    "--train-pairs", "4", "--val-pairs", "2", "--batch-size", "2",
    "--param", "num_points=64", "--option", "points=256", "--seed", "3",
)  # fmt: skip


def test_train_writes_checkpoint_card_and_curve_then_resumes(cli: RunCli, tmp_path: Path) -> None:
    res = cli("train", "pointnetlk-analytic", "--out", "net.pt", "--epochs", "1", *TINY)
    assert res.returncode == 0, res.stderr
    assert "epoch   1" in res.stdout and "best epoch" in res.stdout
    ckpt = tmp_path / "net.pt"
    card = json.loads((tmp_path / "net.card.json").read_text())
    assert card["sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert card["command"].startswith("regbench train pointnetlk-analytic --out net.pt")
    assert card["generator"]["dataset"] == "synthetic" and card["generator"]["seed"] == 3
    assert card["generator"]["options"]["points"] == 256
    assert [h["epoch"] for h in card["history"]] == [0, 1]  # 0 = the untrained network
    assert card["epochs"] == 1 and card["wall_seconds"] > 0
    assert set(card["final"]) == {"train_loss", "val_loss", "val_pose_error"}
    for h in card["history"]:  # the spread of the per-pair errors beside their mean
        assert h["extras"]["pose_error_median"] >= 0 and 0 <= h["extras"]["converged"] <= 1
    assert "converged" in res.stdout
    assert (tmp_path / "net.loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    res = cli("train", "pointnetlk-analytic", "--out", "net.pt", "--epochs", "2", "--resume", *TINY)
    assert res.returncode == 0, res.stderr
    resumed = json.loads((tmp_path / "net.card.json").read_text())
    assert [h["epoch"] for h in resumed["history"]] == [0, 1, 2]
    assert resumed["history"][:2] == card["history"]
    assert len(resumed["sessions"]) == 2 and resumed["sessions"][1]["epochs"] == [2, 2]
    assert resumed["wall_seconds"] > card["wall_seconds"]
    assert "new_validation_split" not in resumed["sessions"][1]  # same split: nothing re-measured
    assert resumed["best"] == card["best"] or resumed["best"]["epoch"] == 2

    # The checkpoint is a weights file any run can use.
    res = cli(
        "run", "--methods", "pointnetlk-analytic", "--param", "pointnetlk-analytic.weights=" + str(ckpt),
        "--pairs", "2", "--points", "500", "--quiet",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    (run_dir,) = run_dirs(tmp_path / "results")
    records = pd.read_csv(run_dir / "records.csv")
    assert (records["status"] == "ok").all()
    diagnostics = json.loads(records["diagnostics"].iloc[0])
    assert diagnostics["weights_sha256"] == resumed["sha256"][:12]
    assert diagnostics["weights_format"] == "regbench"


def test_resume_on_another_validation_split_measures_again(cli: RunCli, tmp_path: Path) -> None:
    """A resumed session that changes the validation split re-measures the checkpoint it starts from and
    the untrained network on the new split, so that "best" and "untrained" refer to the split in use."""
    assert cli("train", "pointnetlk", "--out", "a.pt", "--epochs", "1", *TINY).returncode == 0
    wider = (*TINY[:2], "--val-pairs", "3", *TINY[4:])
    res = cli("train", "pointnetlk", "--out", "a.pt", "--epochs", "2", "--resume", *wider)
    assert res.returncode == 0, res.stderr
    card = json.loads((tmp_path / "a.card.json").read_text())
    session = card["sessions"][1]
    assert session["new_validation_split"] is True
    assert "new validation split from epoch 2: resumed checkpoint" in res.stdout
    assert card["validation_split"]["val_pairs"] == [4, 7]
    # The untrained network on the new split is exactly epoch 0 of a fresh training on that split.
    assert cli("train", "pointnetlk", "--out", "b.pt", "--epochs", "1", *wider).returncode == 0
    fresh = json.loads((tmp_path / "b.card.json").read_text())
    assert session["untrained"]["val_pose_error"] == fresh["history"][0]["val_pose_error"]
    assert card["untrained"] == session["untrained"]
    # "best" is either the re-measured starting checkpoint or a later epoch, all on the new split.
    assert card["best"]["val_pose_error"] <= session["resumed_checkpoint"]["val_pose_error"]
    assert card["history"][0] != fresh["history"][0]  # the old epoch 0 stays as it was measured


def test_train_refuses_what_it_cannot_train(cli: RunCli, tmp_path: Path) -> None:
    res = cli("train", "icp", "--out", "icp.pt")
    assert res.returncode == 1 and "'icp' is not trainable" in res.stderr
    res = cli("train", "pointnetlk", "--out", "absent.pt", "--resume")
    assert res.returncode == 1 and "absent.card.json is missing" in res.stderr
    res = cli("train", "pointnetlk", "--out", "x.pt", "--option", "pointz=3", *TINY[:2])
    assert res.returncode == 1 and "pointz" in res.stderr
    assert not (tmp_path / "x.pt").exists()


@pytest.mark.slow
def test_ctrl_c_mid_epoch_keeps_the_last_finished_epoch_and_its_resume_command_works(tmp_path: Path) -> None:
    """SIGINT lands inside an epoch (the training stops at its next batch): exit 130, the checkpoint and
    card on disk are those of the last finished epoch, and the printed --resume command finishes it."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    args = ("train", "pointnetlk", "--out", "net.pt", "--epochs", "2", *TINY)
    proc = subprocess.Popen(
        regbench_argv(*args), cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    card_file = tmp_path / "net.card.json"
    while proc.poll() is None and not card_file.is_file():  # written after epoch 0 (the untrained net)
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate()
    assert proc.returncode == 130, stderr
    card = json.loads(card_file.read_text())
    finished = card["epochs"]
    assert finished < 2 and [h["epoch"] for h in card["history"]] == list(range(finished + 1))
    assert card["sha256"] == hashlib.sha256((tmp_path / "net.pt").read_bytes()).hexdigest()
    assert f"epoch {finished} is the last finished one" in stderr
    (command,) = [
        line.removeprefix("continue with: ") for line in stderr.splitlines() if line.startswith("continue")
    ]
    argv = shlex.split(command)
    assert argv[:2] == ["regbench", "train"] and "--resume" in argv

    res = subprocess.run(regbench_argv(*argv[1:]), cwd=tmp_path, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    resumed = json.loads(card_file.read_text())
    assert [h["epoch"] for h in resumed["history"]] == [0, 1, 2]
    assert resumed["history"][: finished + 1] == card["history"]  # the kept epochs, as they were measured


def test_resume_reads_the_training_state_and_says_what_is_wrong_with_it(cli: RunCli, tmp_path: Path) -> None:
    """A broken state is a one-line error naming it; another registrar's state is refused; a lost card is
    written again from the state; a training without a state (from an older regbench) resumes from its
    best weights, with a warning saying so."""
    assert cli("train", "pointnetlk-analytic", "--out", "net.pt", "--epochs", "1", *TINY).returncode == 0
    state = tmp_path / "net.train-state.pt"
    kept = state.read_bytes()
    resume = ("train", "pointnetlk-analytic", "--out", "net.pt", "--epochs", "2", "--resume", *TINY)

    state.write_bytes(kept[: len(kept) // 2])  # what a non-atomic save killed midway would leave
    res = cli(*resume)
    assert res.returncode == 1 and "net.train-state.pt is corrupt" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr

    state.write_bytes(kept)
    res = cli("train", "pointnetlk", "--out", "net.pt", "--epochs", "2", "--resume", *TINY)
    assert res.returncode == 1 and "is a training of 'pointnetlk-analytic', not of 'pointnetlk'" in res.stderr

    card_file = tmp_path / "net.card.json"
    card = card_file.read_text()
    card_file.unlink()  # the state holds the card: a lost one is written again from it
    res = cli("train", "pointnetlk-analytic", "--out", "net.pt", "--epochs", "1", "--resume", *TINY)
    assert res.returncode == 0, res.stderr
    assert json.loads(card_file.read_text())["history"] == json.loads(card)["history"]

    state.unlink()
    res = cli(*resume)
    assert res.returncode == 0, res.stderr
    assert "net.train-state.pt is missing" in res.stderr and "fresh optimiser moments" in res.stderr
    card = json.loads((tmp_path / "net.card.json").read_text())
    assert [h["epoch"] for h in card["history"]] == [0, 1, 2] and state.is_file()


def test_a_new_validation_split_keeps_best_and_checkpoint_consistent(cli: RunCli, tmp_path: Path) -> None:
    """Resuming after a last epoch that is not the best, on a new validation split: the resumed (last)
    weights and the kept best checkpoint are both measured on it, and "best" names the better of the two
    with its own numbers; the checkpoint file holds that epoch's weights."""
    assert cli("train", "pointnetlk", "--out", "a.pt", "--epochs", "3", *TINY).returncode == 0
    before = json.loads((tmp_path / "a.card.json").read_text())
    kept_epoch = before["best"]["epoch"]
    assert kept_epoch < 3  # (seed 3: the last epoch is not the best, at one thread or two)
    sha = before["sha256"]
    wider = (*TINY[:2], "--val-pairs", "3", *TINY[4:])
    res = cli("train", "pointnetlk", "--out", "a.pt", "--epochs", "3", "--resume", *wider)
    assert res.returncode == 0, res.stderr
    card = json.loads((tmp_path / "a.card.json").read_text())
    resumed = card["sessions"][-1]["resumed_checkpoint"]
    best = card["best"]
    if best["epoch"] == kept_epoch:  # the kept checkpoint, measured itself: not the resumed weights' numbers
        assert best["val_pose_error"] <= resumed["val_pose_error"]
        assert best["val_pose_error"] != resumed["val_pose_error"] and card["sha256"] == sha
    else:  # the resumed weights won on the new split: they are now the checkpoint
        assert best["epoch"] == 3 and best["val_pose_error"] == resumed["val_pose_error"]
        assert card["sha256"] != sha
