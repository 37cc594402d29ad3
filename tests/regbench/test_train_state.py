"""The training state ``regbench train --resume`` continues from: what it restores, and how it is written.

The end-to-end property (a killed and resumed training equals the uninterrupted one) is in
tests/cli/test_train_resume.py; here are the parts it rests on, each on every generator / every field.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
import torch

from regbench.errors import ConfigError
from regbench.harness.train.train_state import (
    atomic_write,
    load_state,
    remove_temps,
    save_state,
    set_rng_states,
    state_path,
    temp_path,
)
from regbench.torchops import Adam


def _draws() -> tuple[list[float], list[float], list[float]]:
    """A few numbers from each global generator a training hook might use."""
    return torch.rand(4).tolist(), np.random.random(4).tolist(), [random.random() for _ in range(4)]


def _model_and_adam(seed: int) -> tuple[torch.nn.Module, Adam]:
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(3, 5), torch.nn.BatchNorm1d(5), torch.nn.Linear(5, 1))
    return model, Adam([([p for p in model.parameters()], 1e-2)], weight_decay=1e-3)


def _steps(model: torch.nn.Module, adam: Adam, start: int, count: int) -> list[float]:
    losses = []
    for k in range(start, start + count):
        x = torch.from_numpy(np.random.default_rng(k).normal(size=(8, 3)).astype(np.float32))
        loss = (model(x) ** 2).mean()
        adam.zero_grad()
        loss.backward()
        adam.step()
        losses.append(float(loss.detach()))
    return losses


def test_a_saved_state_restores_every_global_generator(tmp_path: Path) -> None:
    """torch, numpy's global and python's random each continue from where the save found them."""
    model, adam = _model_and_adam(0)
    torch.manual_seed(11)
    np.random.seed(12)
    random.seed(13)
    _draws()  # somewhere in the streams, not at their seeds
    save_state(tmp_path / "s.pt", module=model, optimiser=adam, card={"epochs": 3, "history": []})
    expected = _draws()
    torch.manual_seed(99)
    np.random.seed(99)
    random.seed(99)
    assert _draws() != expected  # the reseeding alone does not give them back
    set_rng_states(load_state(tmp_path / "s.pt").rng)
    got = _draws()
    for name, want, have in zip(("torch", "numpy", "python"), expected, got, strict=True):
        assert have == want, name


def test_weights_and_adam_moments_restored_continue_bit_for_bit(tmp_path: Path) -> None:
    """Three steps, save, three more: a fresh model and optimiser loaded from the save take the same
    last three steps exactly (weights, BatchNorm statistics, moments, step count)."""
    model, adam = _model_and_adam(0)
    _steps(model, adam, 0, 3)
    save_state(tmp_path / "s.pt", module=model, optimiser=adam, card={"epochs": 1, "history": []})
    want = _steps(model, adam, 3, 3)

    other, other_adam = _model_and_adam(1)  # another init: everything must come from the file
    state = load_state(tmp_path / "s.pt")
    other.load_state_dict(state.module)
    other_adam.load_state_dict(state.optimiser)
    assert _steps(other, other_adam, 3, 3) == want
    for (name, a), b in zip(model.state_dict().items(), other.state_dict().values(), strict=True):
        assert a.equal(b), name

    fresh, fresh_adam = _model_and_adam(1)  # the weights alone (what a resume used to do) do not
    fresh.load_state_dict(state.module)
    assert _steps(fresh, fresh_adam, 3, 3) != want


def test_adam_refuses_moments_of_other_parameters() -> None:
    """Another count or another shape of parameters: a ValueError, never moments copied into the wrong
    tensors (the training names the state file in its ConfigError)."""
    _, adam = _model_and_adam(0)
    state = adam.state_dict()
    with pytest.raises(ValueError, match="moments of 2 tensors"):
        Adam([(list(torch.nn.Linear(2, 2).parameters()), 1e-2)]).load_state_dict(state)
    wider = torch.nn.Sequential(torch.nn.Linear(3, 6), torch.nn.BatchNorm1d(6), torch.nn.Linear(6, 1))
    with pytest.raises(ValueError, match="moments of shape"):
        Adam([(list(wider.parameters()), 1e-2)]).load_state_dict(state)


def test_atomic_write_leaves_the_old_file_whole_when_the_write_fails(tmp_path: Path) -> None:
    path = tmp_path / "net.card.json"
    path.write_text("old")

    def half_then_fail(tmp: Path) -> None:
        tmp.write_text("ne")
        raise KeyboardInterrupt  # stands for anything that stops a save midway

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, half_then_fail)
    assert path.read_text() == "old" and not temp_path(path).exists()
    atomic_write(path, lambda tmp: tmp.write_text("new"))
    assert path.read_text() == "new" and not temp_path(path).exists()
    assert temp_path(path).name == "net.card.tmp.json"  # the suffix kept: matplotlib picks the format by it


def test_remove_temps_clears_what_a_killed_save_left(tmp_path: Path) -> None:
    out = tmp_path / "net.pt"
    paths = [out, state_path(out), tmp_path / "net.card.json", tmp_path / "net.loss.png"]
    for path in paths:
        temp_path(path).write_text("half")
    out.write_text("kept")
    remove_temps(paths)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["net.pt"]


@pytest.mark.parametrize(
    ("content", "reason"),
    [
        (b"", "is corrupt"),
        (b"PK\x03\x04 truncated", "is corrupt"),
        (None, "not a regbench training state"),
    ],
    ids=["empty", "truncated", "foreign"],
)
def test_a_broken_state_is_a_one_line_error_naming_the_file(
    tmp_path: Path, content: bytes | None, reason: str
) -> None:
    path = tmp_path / "net.train-state.pt"
    if content is None:
        torch.save({"weights": torch.zeros(2)}, path)
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigError) as info:
        load_state(path)
    assert str(path) in info.value.message and reason in info.value.message
    assert "\n" not in info.value.message
