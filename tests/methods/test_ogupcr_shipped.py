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
from regbench.methods.ogupcr.learned import shipped_weights
from regbench.perturb import PerturbationSpec, job_rng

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
