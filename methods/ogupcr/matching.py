"""Initial correspondences: Lowe-ratio weights, top-k matches in both directions (docs/algorithms.md §6.3)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

#: Ratio distances: the released code's cosine distance 1 − cos, or the paper's Euclidean distance.
LOWE_MODES = ("cosine", "euclidean")


#: Below any cosine of unit vectors: the value of padding and of removed entries.
_LOW = -3.0
#: Entries per group of the two-level top-2 below.
_GROUP = 64


def _first_max(x: torch.Tensor, best: torch.Tensor, dim: int) -> torch.Tensor:
    """Index of the first entry of ``x`` along ``dim`` equal to ``best`` (argmax returns the first)."""
    return (x == best.unsqueeze(dim)).to(torch.uint8).argmax(dim)


def _top2_rows(sim: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best column index, best and second-best value of every row of an (R, C) tile.

    Two levels, because max-with-indices and topk are several times slower than a value-only ``amax`` on
    wide CPU rows: the maxima of groups of :data:`_GROUP` columns, the winning group (the first that holds
    the row's best), then the index and the runner-up inside it; the second-best value is the larger of the
    runner-up inside the winning group and the second-largest group maximum. Exact, ties included (a tied
    best gives second = best and the first column holding it)."""
    R, C = sim.shape
    if C % _GROUP:
        sim = torch.nn.functional.pad(sim, (0, _GROUP - C % _GROUP), value=_LOW)
    groups = sim.view(R, -1, _GROUP)  # (R, G, group)
    gmax = groups.amax(2)  # (R, G)
    best = gmax.amax(1)
    g = _first_max(gmax, best, 1)
    inside = groups[torch.arange(R, device=sim.device), g]  # (R, group)
    second = inside.topk(2, 1).values[:, 1]
    if gmax.shape[1] > 1:
        second = torch.maximum(second, gmax.topk(2, 1).values[:, 1])
    return g * _GROUP + _first_max(inside, best, 1), best, second


def _top2_cols(sim: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best row index, best and second-best value of every column of an (R, C) tile: as
    :func:`_top2_rows`, grouping rows, so that nothing is transposed (a transposed copy of the tile cost
    more than the reductions)."""
    R, C = sim.shape
    if R % _GROUP:
        sim = torch.nn.functional.pad(sim, (0, 0, 0, _GROUP - R % _GROUP), value=_LOW)
    groups = sim.view(-1, _GROUP, C)  # (G, group, C)
    gmax = groups.amax(1)  # (G, C)
    best = gmax.amax(0)
    g = _first_max(gmax, best, 0)
    inside = groups[g, :, torch.arange(C, device=sim.device)]  # (C, group)
    second = inside.topk(2, 1).values[:, 1]
    if gmax.shape[0] > 1:
        second = torch.maximum(second, gmax.topk(2, 0).values[1])
    return g * _GROUP + _first_max(inside, best, 1), best, second


def _ratio_weights(best: torch.Tensor, second: torch.Tensor, mode: str) -> torch.Tensor:
    """w = 1 − d(1st)/d(2nd) from the two highest cosine similarities of unit descriptors."""
    if mode == "cosine":
        d1, d2 = (1.0 - best).clamp(min=1e-9), (1.0 - second).clamp(min=1e-9)
    else:
        d1 = (2.0 - 2.0 * best).clamp(min=0.0).sqrt().clamp(min=1e-9)
        d2 = (2.0 - 2.0 * second).clamp(min=0.0).sqrt().clamp(min=1e-9)
    return (1.0 - d1 / d2).clamp(min=0.0)


def _merge(
    running: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    block: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Merge a later block's (best index, best, second) into the running ones of the same rows.

    A strictly greater best replaces the running one, so ties keep the earlier (lower) index, as a single
    max over the whole row would."""
    idx, best, second = running
    bidx, bbest, bsecond = block
    new_best = bbest > best
    second = torch.where(new_best, torch.maximum(best, bsecond), torch.maximum(second, bbest))
    return torch.where(new_best, bidx, idx), torch.where(new_best, bbest, best), second


def lowe_weights(
    fa: torch.Tensor, fb: torch.Tensor, mode: str = "cosine", block: int = 2048
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lowe-ratio matches in both directions from one pass over the similarity matrix fa · fbᵀ.

    The matrix is visited in (block × block) tiles, never whole. On 128×128 frames (~14k × 14k
    similarities) one torch thread takes ~0.6 of the time of full-width row strips (the tile's matmul and
    reductions stay in cache); two threads on a busy machine took about the same time either way.

    Args:
        fa: (Na, D) and fb: (Nb, D) unit-norm descriptors (Na, Nb ≥ 2).
        mode: ``cosine`` — d = max(1 − cos, 1e-9) (the code; on unit vectors ½‖a − b‖², a squared ratio);
            ``euclidean`` — d = ‖a − b‖ (the paper), clamped at 1e-9 likewise.
        block: tile side (bounds memory at block² similarities).

    Returns:
        (nearest fb row of each fa row (Na,), its weight (Na,), nearest fa row of each fb row (Nb,), its
        weight (Nb,)); weights w = 1 − d(1st)/d(2nd) in [0, 1].
    """
    if mode not in LOWE_MODES:
        raise ValueError(f"lowe mode must be one of {LOWE_MODES}, got {mode!r}")

    def empty(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        low = torch.full((n,), _LOW, dtype=fa.dtype, device=fa.device)
        return torch.zeros(n, dtype=torch.int64, device=fa.device), low, low.clone()

    rows = empty(fa.shape[0])
    cols = empty(fb.shape[0])
    for i in range(0, fa.shape[0], block):
        a = fa[i : i + block]
        row = empty(a.shape[0])
        for j in range(0, fb.shape[0], block):
            sim = a @ fb[j : j + block].T
            cidx, cbest, csecond = _top2_cols(sim)
            c = slice(j, j + sim.shape[1])
            merged = _merge((cols[0][c], cols[1][c], cols[2][c]), (cidx + i, cbest, csecond))
            for running, value in zip(cols, merged, strict=True):
                running[c] = value
            ridx, rbest, rsecond = _top2_rows(sim)
            row = _merge(row, (ridx + j, rbest, rsecond))
        for running, value in zip(rows, row, strict=True):
            running[i : i + a.shape[0]] = value
    return rows[0], _ratio_weights(rows[1], rows[2], mode), cols[0], _ratio_weights(cols[1], cols[2], mode)


@dataclass(frozen=True)
class Correspondences:
    """2k matches between source and target pixels (P→Q first, then Q→P; duplicates allowed).

    Attributes:
        src, tgt: (M,) int64 pixel indices (row-major) into the source / target images.
        weight: (M,) Lowe weights (0 where either end has no depth).
    """

    src: torch.Tensor
    tgt: torch.Tensor
    weight: torch.Tensor

    def __len__(self) -> int:
        return int(self.src.shape[0])


def top_k_both_ways(
    fp: torch.Tensor,
    fq: torch.Tensor,
    valid_p: torch.Tensor,
    valid_q: torch.Tensor,
    k: int,
    mode: str = "cosine",
) -> Correspondences:
    """The k highest-weight P→Q matches and the k highest-weight Q→P matches, concatenated.

    Only valid pixels take part (an invalid one would have weight 0 anyway); k is capped at the number of
    valid pixels on the querying side, so a small image gives fewer than 2k matches.

    Args:
        fp: (Np, D), fq: (Nq, D) unit descriptors of every pixel; valid_p (Np,), valid_q (Nq,) bool.
        k: matches per direction.
    """
    ip = torch.nonzero(valid_p).squeeze(1)
    iq = torch.nonzero(valid_q).squeeze(1)
    if ip.numel() < 2 or iq.numel() < 2:
        raise ValueError(f"need ≥ 2 valid pixels per view, got {ip.numel()} and {iq.numel()}")
    nn_pq, w_pq, nn_qp, w_qp = lowe_weights(fp[ip], fq[iq], mode)
    top_p = torch.topk(w_pq, k=min(k, ip.numel())).indices
    top_q = torch.topk(w_qp, k=min(k, iq.numel())).indices
    src = torch.cat((ip[top_p], ip[nn_qp[top_q]]))
    tgt = torch.cat((iq[nn_pq[top_p]], iq[top_q]))
    return Correspondences(src, tgt, torch.cat((w_pq[top_p], w_qp[top_q])))
