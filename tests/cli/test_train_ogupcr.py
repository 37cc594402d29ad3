"""``regbench train og-upcr``: unsupervised training of og-upcr's learned backbone, end to end.

The quick profile lowers the loss and writes a card; training on a user's own RGB-D pairs (``rgbd:`` a
pair list) gives the same losses and weights when every ground-truth pose in the list is garbage; a dataset
without RGB-D frames, and the pose error as the selection rule, are refused in one line; the checkpoint
runs as ``og-upcr@learned``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from PIL import Image
from scipy.spatial.transform import Rotation

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset

from .conftest import RunCli, run_dirs

ONE_THREAD = ("--threads", "1", "--quiet")
#: A short training on the pair list: 4 training and 2 validation pairs at 48×48, 2 epochs.
SHORT = (
    "--train-pairs", "4", "--val-pairs", "2", "--batch-size", "2", "--epochs", "2", "--lr", "1e-3",
    "--param", "image_size=48", "--param", "train_corres=60", *ONE_THREAD,
)  # fmt: skip
PAIRS = 6
SIZE = 48
DEPTH_SCALE = 0.0002  # metres per stored unit: 0.2 mm, so the 16-bit PNG keeps the depth to 0.1 mm


def _write_pair_lists(root: Path) -> tuple[Path, Path]:
    """rgbd-rooms pairs written as a user's own data (PNG colour, 16-bit PNG depth) with two pair lists:
    ``true.csv`` with each pair's ground truth, ``garbage.csv`` with random rigid transforms instead."""
    dataset = RGBDRoomsDataset(pairs=PAIRS, seed=11, resolution=SIZE, rooms=3)
    rng = np.random.default_rng(5)
    header = "pair_id,source_color,source_depth,target_color,target_depth,fx,fy,cx,cy,depth_scale,gt\n"
    rows = {"true": [header], "garbage": [header]}
    for k, pair_id in enumerate(dataset.pair_ids()):
        pair = dataset.load(pair_id)
        names = []
        for side, frame in (("source", pair.source_rgbd), ("target", pair.target_rgbd)):
            assert frame is not None
            color = np.round(frame.color * 255).astype(np.uint8)
            depth = np.round(frame.depth / DEPTH_SCALE).astype(np.uint16)
            Image.fromarray(color).save(root / f"{k}-{side}.png")
            Image.fromarray(depth).save(root / f"{k}-{side}-depth.png")
            names += [f"{k}-{side}.png", f"{k}-{side}-depth.png"]
        K = pair.source_rgbd.K
        assert pair.T_gt is not None
        garbage = np.eye(4)
        garbage[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        garbage[:3, 3] = rng.uniform(-3, 3, 3)
        for name, T in (("true", pair.T_gt), ("garbage", garbage)):
            gt = " ".join(f"{v:.17g}" for v in T.reshape(-1))
            camera = ",".join(f"{float(v):.17g}" for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2], DEPTH_SCALE))
            rows[name].append(f"{pair_id},{','.join(names)},{camera},{gt}\n")
    for name, lines in rows.items():
        (root / f"{name}.csv").write_text("".join(lines))
    return root / "true.csv", root / "garbage.csv"


@pytest.fixture(scope="module")
def pair_lists(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    return _write_pair_lists(tmp_path_factory.mktemp("rgbd-pairs"))


def _card(path: Path) -> dict:
    return json.loads(path.read_text())


@pytest.mark.slow
def test_quick_training_lowers_the_loss_and_writes_a_card(cli: RunCli, tmp_path: Path) -> None:
    """``--quick`` (the CI profile: 4 + 2 rooms pairs at 64×64, 3 epochs): the training loss falls, the kept
    epoch beats the untrained network on the validation loss, and the card says what was trained on what."""
    res = cli("train", "og-upcr", "--out", "og.pt", "--quick", *ONE_THREAD)
    assert res.returncode == 0, res.stderr
    card = _card(tmp_path / "og.card.json")
    history = card["history"]
    assert [h["epoch"] for h in history] == [0, 1, 2, 3]
    train = [h["train_loss"] for h in history[1:]]
    assert train[-1] < 0.9 * train[0], train  # (seed 0, one thread: 1.72 → 1.26)
    assert card["best"]["epoch"] > 0 and card["best"]["val_loss"] < card["untrained"]["val_loss"]
    assert card["select"] == "loss" and "monitoring only" in card["ground_truth"]
    gen = card["generator"]
    assert gen["dataset"] == "rgbd-rooms" and gen["options"]["photometric"] is True
    assert (gen["train_pairs"], gen["val_pairs"], gen["options"]["resolution"]) == (4, 2, 64)
    assert card["params"]["descriptors"] == "learned" and card["params"]["image_size"] == 64
    assert card["architecture"] == {
        "variant": "urr",
        "feat_dim": 32,
        "widths": [32, 64, 96],
        "depth_scale": 3.0,
    }
    for h in history:  # the loss parts, and the GT pose error beside them for monitoring
        assert {"rgb", "depth", "corr", "gt_rre_deg", "gt_rte_m"} <= set(h["extras"])
    ckpt = tmp_path / "og.pt"
    assert card["sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert card["size_bytes"] == ckpt.stat().st_size < 16e6
    assert (tmp_path / "og.loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "og.train-state.pt").is_file()
    assert "val pose error (GT, monitoring only)" in res.stdout and "val loss" in res.stdout


@pytest.mark.slow
@pytest.mark.parametrize("objective", ["render", "render+distill"])
def test_training_never_reads_a_ground_truth_pose(
    cli: RunCli, tmp_path: Path, pair_lists: tuple[Path, Path], objective: str
) -> None:
    """Two trainings on the same frames, one with every pair's ground truth replaced by a random rigid
    transform: the same training and validation losses (and parts) epoch by epoch, the same kept epoch and
    weights. Only the monitoring-only pose error sees the difference. With ``distill`` the teacher's poses
    (from the frames alone) must also have reached the loss."""
    true_list, garbage_list = pair_lists
    cards = {}
    for name, listed in (("true", true_list), ("garbage", garbage_list)):
        res = cli(
            "train", "og-upcr", "--out", f"{name}.pt", "--dataset", f"rgbd:{listed}", *SHORT,
            "--param", f"train_objective={objective}",
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        cards[name] = _card(tmp_path / f"{name}.card.json")
    a, b = cards["true"], cards["garbage"]
    assert a["generator"]["dataset"] == "rgbd" and a["generator"]["options"]["root"] == str(true_list)
    kept = ("rgb", "depth", "corr", "n_matches")
    if "distill" in objective:
        kept += ("distill", "teacher_used")
        assert any(h["extras"]["teacher_used"] > 0 for h in a["history"])

    def losses(card: dict) -> list:
        return [(h["train_loss"], h["val_loss"], {k: h["extras"][k] for k in kept}) for h in card["history"]]

    assert json.dumps(losses(a)) == json.dumps(losses(b))  # exact, NaN (epoch 0's train loss) included
    assert a["best"]["epoch"] == b["best"]["epoch"]
    # The same weights (not the same file bytes: torch.save names the archive's records after the file).
    saved = [torch.load(tmp_path / f"{n}.pt", weights_only=True)["state_dict"] for n in ("true", "garbage")]
    assert saved[0].keys() == saved[1].keys()
    assert all(torch.equal(saved[0][k], saved[1][k]) for k in saved[0])
    assert a["best"]["val_loss"] == b["best"]["val_loss"]
    # The garbage did reach the monitoring: every epoch's pose error differs.
    assert all(
        x["val_pose_error"] != y["val_pose_error"] for x, y in zip(a["history"], b["history"], strict=True)
    )
    assert all(h["extras"]["gt_rre_deg"] > 5 for h in b["history"])


def test_train_refuses_data_and_settings_it_cannot_train_on(cli: RunCli, tmp_path: Path) -> None:
    """One line each, before anything is written: clouds without RGB-D frames (naming the dataset), a
    perturbation that drops the frames, the GT pose error as the selection rule, --quick without a profile."""
    res = cli(
        "train", "og-upcr", "--out", "x.pt", "--dataset", "synthetic", "--train-pairs", "2", *ONE_THREAD
    )
    assert res.returncode == 1
    assert (
        "dataset 'synthetic' has no RGB-D frames" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    )
    small = ("--train-pairs", "2", "--val-pairs", "1", "--option", "resolution=32", *ONE_THREAD)
    for flags, which in (
        (("--val-perturb", "noise=0.001"), "validation"),
        (("--perturb", "noise=0.001", "--val-perturb", "rotate=1"), "training"),
    ):
        res = cli("train", "og-upcr", "--out", "x.pt", *flags, *small)
        assert res.returncode == 1, res.stderr
        assert f"{which} perturbation 'noise=0.001' drops the pairs' RGB-D frames" in res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    res = cli("train", "og-upcr", "--out", "x.pt", "--select", "pose_error", *small)
    assert res.returncode == 1 and "og-upcr trains without ground truth" in res.stderr
    res = cli("train", "pointnetlk", "--out", "x.pt", "--quick")
    assert res.returncode == 1 and "'pointnetlk' has no quick profile" in res.stderr
    assert not any(tmp_path.glob("x.*"))


@pytest.mark.slow
def test_a_trained_checkpoint_runs_as_og_upcr_learned(
    cli: RunCli, tmp_path: Path, pair_lists: tuple[Path, Path]
) -> None:
    """The checkpoint of ``train og-upcr`` is ``weights=`` of ``og-upcr@learned`` (its sha in every record);
    the random control runs beside it; the hand-crafted default records no backbone."""
    true_list, _ = pair_lists
    args = ("--train-pairs", "2", "--val-pairs", "1", "--epochs", "1", "--batch-size", "2", *SHORT[8:])
    res = cli("train", "og-upcr", "--out", "og.pt", "--dataset", f"rgbd:{true_list}", *args)
    assert res.returncode == 0, res.stderr
    sha = _card(tmp_path / "og.card.json")["sha256"]
    fast = "grpa_iterations=2"
    res = cli(
        "run", "--methods", "og-upcr@learned,og-upcr@learned-random,og-upcr",
        "--dataset", f"rgbd:{true_list}", "--pairs", "1", "--quiet", "--threads", "1",
        "--param", "og-upcr@learned.weights=og.pt", "--param", f"og-upcr@learned.{fast}",
        "--param", f"og-upcr@learned-random.{fast}", "--param", f"og-upcr.{fast}",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    (run_dir,) = run_dirs(tmp_path / "results")
    records = pd.read_csv(run_dir / "records.csv").set_index("registrar_label")
    assert (records["status"] == "ok").all(), records["error_message"]
    diag = {label: json.loads(records.loc[label, "diagnostics"]) for label in records.index}
    assert diag["og-upcr@learned"]["weights_sha256"] == sha[:12]
    assert diag["og-upcr@learned"]["descriptors"] == "learned:urr"
    assert diag["og-upcr@learned-random"]["weights_sha256"] == "random"
    assert "descriptors" not in diag["og-upcr"] and "weights_sha256" not in diag["og-upcr"]


def test_info_names_the_handcrafted_default_and_what_differs_from_pointmbf(cli: RunCli) -> None:
    res = cli("info", "og-upcr")
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    assert "by default with **hand-crafted** descriptors" in text
    assert "What differs from PointMBF" in text and "KPConv" in text
    for name in ("learned", "learned-random", "learned-baseline", "learned-ocid", "learned-full"):
        assert f"og-upcr@{name}:" in text


@pytest.mark.slow
def test_a_resumed_training_equals_the_uninterrupted_one(
    cli: RunCli, tmp_path: Path, pair_lists: tuple[Path, Path]
) -> None:
    """1 epoch, then ``--resume`` to 2, gives the losses and weights of 2 epochs at once (one thread)."""
    data = ("--dataset", f"rgbd:{pair_lists[0]}")
    once = SHORT  # 2 epochs
    first = tuple("1" if SHORT[i - 1] == "--epochs" else a for i, a in enumerate(SHORT))
    assert cli("train", "og-upcr", "--out", "whole.pt", *data, *once).returncode == 0
    assert cli("train", "og-upcr", "--out", "parts.pt", *data, *first).returncode == 0
    res = cli("train", "og-upcr", "--out", "parts.pt", *data, *once, "--resume")
    assert res.returncode == 0, res.stderr
    whole, parts = _card(tmp_path / "whole.card.json"), _card(tmp_path / "parts.card.json")

    def kept(card: dict) -> str:
        return json.dumps([{k: v for k, v in h.items() if k != "seconds"} for h in card["history"]])

    assert kept(whole) == kept(parts) and len(parts["sessions"]) == 2
    states = [
        torch.load(tmp_path / f"{n}.train-state.pt", weights_only=True)["module"] for n in ("whole", "parts")
    ]
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
