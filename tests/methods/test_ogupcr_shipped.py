"""The shipped og-upcr checkpoint: its card, the documented command that made it, and what training adds.

The checkpoint is ``methods/weights/og-upcr.pt`` (``og-upcr@learned``), made by the README's training
command; these tests read the card beside it and re-run that command's first steps.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from regbench.datasets.rgbd_rooms import RGBDRoomsDataset
from regbench.harness.run.provenance import cpu_model
from regbench.harness.train.train import (
    TrainSpec,
    _build,
    _noop,
    _open_dataset,
    _seed_globals,
    _validate,
    resolve_spec,
)
from regbench.methods.ogupcr.learned import _camera_gt, shipped_weights
from regbench.methods.ogupcr.matching import top_k_both_ways
from regbench.methods.ogupcr.registrar import OGUPCR
from regbench.perturb import PerturbationSpec, job_rng
from regbench.types import Pair

ROOT = Path(__file__).resolve().parents[2]
CHECKPOINT = shipped_weights()
CARD = CHECKPOINT.with_suffix(".card.json")
#: The CPU the shipped checkpoint was trained on (lscpu's model name); its card predates the ``cpu`` field.
TRAINED_ON_CPU = "AMD EPYC"


def _documented_command() -> str:
    """The full training command as the README gives it (the first ``regbench train og-upcr --out
    og-upcr.pt …`` line of its code blocks)."""
    found = re.search(
        r"^(regbench train og-upcr --out og-upcr\.pt [^#`\n]*?)\s*$", (ROOT / "README.md").read_text(), re.M
    )
    assert found, "README.md gives no full `regbench train og-upcr --out og-upcr.pt …` command"
    return found.group(1)


def _card() -> dict:
    assert CHECKPOINT.is_file(), f"no shipped checkpoint at {CHECKPOINT}"
    return json.loads(CARD.read_text())


def test_the_shipped_checkpoint_has_its_card() -> None:
    card = _card()
    assert card["sha256"] == hashlib.sha256(CHECKPOINT.read_bytes()).hexdigest()
    assert CHECKPOINT.stat().st_size < 16e6
    assert card["registrar"] == "og-upcr" and card["params"]["descriptors"] == "learned"
    assert card["sessions"][0]["command"] == _documented_command()
    assert all(s["command"].startswith(_documented_command()) for s in card["sessions"])
    assert card["generator"]["dataset"] == "rgbd-rooms"
    assert card["ground_truth"].startswith("monitoring only")
    assert card["epochs"] >= 1 and card["wall_seconds"] > 0
    assert len(card["history"]) == card["epochs"] + 1  # epoch 0 is the untrained network
    assert all(np.isfinite(h["val_loss"]) and h["seconds"] >= 0 for h in card["history"])
    assert card["best"]["val_loss"] < card["untrained"]["val_loss"]  # the kept (shipped) epoch
    assert CHECKPOINT.with_suffix(".loss.png").is_file()


def _spec(card: dict, out: Path) -> TrainSpec:
    """The spec the documented command resolves to, checked against what the card recorded."""
    spec = resolve_spec(TrainSpec(registrar="og-upcr", out=out, seed=0))
    generator = card["generator"]
    assert (spec.dataset, spec.seed) == (generator["dataset"], generator["seed"])
    assert {"pairs": spec.train_pairs + spec.val_pairs, "seed": spec.seed, **spec.dataset_options} == (
        generator["options"]
    )
    assert (spec.train_pairs, spec.val_pairs) == (generator["train_pairs"], generator["val_pairs"])
    return spec


@pytest.mark.slow
def test_the_documented_command_reproduces_the_shipped_checkpoints_first_steps(tmp_path: Path) -> None:
    """The README's command, at one thread and seed 0, regenerates the card's validation pairs and the
    seeded init, and its untrained network's validation loss (epoch 0 of the card's curve: data, init,
    matching, Procrustes, rendering, losses) is bit for bit the card's on the CPU model it was trained on.
    On another CPU the rooms' depth (Open3D's Embree ray caster) differs in the last bits, so there the
    loss must agree to 1e-3 relative. A full epoch is ~4 min here."""
    card = _card()
    spec = _spec(card, tmp_path / "og-upcr.pt")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        registrar, _ = _build(spec, from_checkpoint=False)
        registrar.setup("cpu")
        _seed_globals(spec.seed)
        dataset = _open_dataset(spec)
        ids = list(dataset.pair_ids())[spec.train_pairs : spec.train_pairs + spec.val_pairs]
        identity = PerturbationSpec.parse(spec.val_perturbation or "")
        val = [identity.apply(dataset.load(pid), job_rng(spec.seed, "val", i)) for i, pid in enumerate(ids)]
        batch_size = card["optimiser"]["batch_size"]
        loss, pose_error, _ = _validate(registrar, val, batch_size, spec.seed, _noop)
    finally:
        torch.set_num_threads(before)
    epoch0 = card["history"][0]
    assert epoch0["epoch"] == 0
    if cpu_model() == card.get("cpu", TRAINED_ON_CPU):
        assert loss == epoch0["val_loss"] and pose_error == epoch0["val_pose_error"]
    else:
        assert loss == pytest.approx(epoch0["val_loss"], rel=1e-3)
        assert pose_error == pytest.approx(epoch0["val_pose_error"], rel=1e-3)


def _inlier_share(registrar: OGUPCR, pair: Pair, k: int = 200, radius_m: float = 0.1) -> float:
    """Share of the registrar's top-k Lowe matches both ways (no RO, GL or GRPA) that the pair's ground
    truth puts within ``radius_m`` of each other: how good the descriptors are, before any inlier stage."""
    src = registrar._prepared(pair.source_rgbd, "source")
    tgt = registrar._prepared(pair.target_rgbd, "target")
    fp = torch.from_numpy(registrar._descriptors(src))
    fq = torch.from_numpy(registrar._descriptors(tgt))
    valid_p = torch.from_numpy(src.valid.reshape(-1))
    valid_q = torch.from_numpy(tgt.valid.reshape(-1))
    m = top_k_both_ways(fp, fq, valid_p, valid_q, k)
    T = _camera_gt(pair)
    p = src.camera_points()[m.src.numpy()]
    q = tgt.camera_points()[m.tgt.numpy()]
    moved = p @ T[:3, :3].T + T[:3, 3]
    return float(np.mean(np.linalg.norm(moved - q, axis=1) < radius_m))


@pytest.mark.slow
def test_the_shipped_network_matches_better_than_its_random_init() -> None:
    """On held-out rooms (generator seeds 3, 4 and 5, never trained on; two high- and two low-overlap pairs
    each) the shipped descriptors' raw top-k matches are right far more often than the same network's at
    its seeded random init, on every seed's mean: what training adds, before RO, GL or GRPA."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        trained = OGUPCR(descriptors="learned", weights="default")
        control = OGUPCR(descriptors="learned", weights="random")
        for reg in (trained, control):
            reg.setup("cpu")
        for seed in (3, 4, 5):
            rooms = RGBDRoomsDataset(pairs=4, seed=seed, rooms=4)
            pairs = [rooms.load(i) for i in rooms.pair_ids()]
            ours = np.mean([_inlier_share(trained, p) for p in pairs])
            random_init = np.mean([_inlier_share(control, p) for p in pairs])
            assert ours > random_init + 0.1, (seed, ours, random_init)
    finally:
        torch.set_num_threads(before)
