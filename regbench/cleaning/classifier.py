"""The lightweight MLP of seed 002 §4.4.2: d → 32 (ReLU) → 16 (ReLU) → 1 (sigmoid), trained per cloud.

BCE on the pseudo-labels (positive class weighted #neg/#pos), Adam, early stopping on a 10 % validation
split (patience 5), best epoch kept. The seed trains with batch 32 and lr 1e-4 on a GPU; on CPU this
uses a stratified subsample of at most ``max_train`` labelled points, batch 1024 and lr 1e-3
(docs/algorithms.md §9.4) — :class:`TrainInfo` records what was used. Seeded: the same seed gives the same
network; no global torch random state is touched.
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np
import torch

from regbench.torchops import Adam


@dataclass(frozen=True)
class TrainInfo:
    """What one training used (all recorded on the stage's output)."""

    n_labelled: int
    n_train: int
    n_val: int
    batch: int
    lr: float
    epochs_run: int
    best_epoch: int
    best_val_loss: float
    pos_weight: float

    def as_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


class MLP(torch.nn.Module):
    """d → 32 → 16 → 1 with ReLU; outputs logits. Weights drawn from a given ``torch.Generator``."""

    def __init__(self, d: int, generator: torch.Generator) -> None:
        super().__init__()
        sizes = [d, 32, 16, 1]
        self.layers = torch.nn.ModuleList(torch.nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        with torch.no_grad():
            for layer in self.layers:  # PyTorch's default uniform(±1/√fan_in), from our own generator
                bound = 1.0 / np.sqrt(layer.in_features)
                layer.weight.copy_((torch.rand(layer.weight.shape, generator=generator) * 2 - 1) * bound)
                layer.bias.copy_((torch.rand(layer.bias.shape, generator=generator) * 2 - 1) * bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return self.layers[-1](x).squeeze(-1)


@dataclass
class Classifier:
    """A trained MLP with the standardisation of its inputs."""

    model: MLP
    mean: np.ndarray
    std: np.ndarray
    device: str
    info: TrainInfo

    def probability(self, X: np.ndarray) -> np.ndarray:
        """(N,) P(primary) of (N,d) raw feature rows."""
        Z = torch.as_tensor((X - self.mean) / self.std, dtype=torch.float32, device=self.device)
        with torch.no_grad():
            return torch.sigmoid(self.model(Z)).cpu().numpy().astype(np.float64)


def _stratified(y: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of about ``n`` rows drawn per class in proportion to the class counts."""
    if len(y) <= n:
        return rng.permutation(len(y))
    out = []
    for c in (0, 1):
        idx = np.flatnonzero(y == c)
        take = max(1, round(n * len(idx) / len(y))) if len(idx) else 0
        out.append(rng.choice(idx, min(take, len(idx)), replace=False))
    return rng.permutation(np.concatenate(out))


def train_classifier(
    X: np.ndarray,
    y: np.ndarray,
    *,
    rng: np.random.Generator,
    max_train: int = 20000,
    batch: int = 1024,
    lr: float = 1e-3,
    epochs: int = 50,
    patience: int = 5,
    val_fraction: float = 0.1,
    device: str = "cpu",
) -> Classifier:
    """Train the MLP on labelled rows X (M,d) with labels y (M,) ∈ {0, 1}. Needs both classes."""
    y = np.asarray(y).astype(np.int64)
    if len(np.unique(y)) < 2:
        raise ValueError("the pseudo-labels hold only one class; the MLP needs both")
    idx = _stratified(y, max_train, rng)
    n_val = max(1, round(val_fraction * len(idx)))
    val, train = idx[:n_val], idx[n_val:]
    mean = X[train].mean(axis=0)
    std = np.maximum(X[train].std(axis=0), 1e-9)
    g = torch.Generator().manual_seed(int(rng.integers(2**62)))
    model = MLP(X.shape[1], g).to(device)

    def tensor(a: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
        return torch.as_tensor(a, dtype=dtype, device=device)

    Xt, yt = tensor((X[train] - mean) / std, torch.float32), tensor(y[train], torch.float32)
    Xv, yv = tensor((X[val] - mean) / std, torch.float32), tensor(y[val], torch.float32)
    n_pos = float(yt.sum())
    pos_weight = (len(train) - n_pos) / max(n_pos, 1.0)
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(pos_weight, device=device))
    opt = Adam([(list(model.parameters()), lr)])  # torch.optim.Adam's update, without its 2 s import
    best_loss, best_epoch, best_state, epoch, stale = float("inf"), 0, None, 0, 0
    for epoch in range(1, epochs + 1):
        model.train()
        order = torch.randperm(len(train), generator=g).to(device)
        for start in range(0, len(train), batch):
            b = order[start : start + batch]
            opt.zero_grad()
            loss_fn(model(Xt[b]), yt[b]).backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            val_loss = float(loss_fn(model(Xv), yv))
        if val_loss < best_loss - 1e-6:
            best_loss, best_epoch, stale = val_loss, epoch, 0
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
            if stale >= patience:
                break
    if best_state is not None:
        model.load_state_dict(best_state)
    model.eval()
    info = TrainInfo(len(y), len(train), n_val, batch, lr, epoch, best_epoch, best_loss, pos_weight)
    return Classifier(model, mean, std, device, info)
