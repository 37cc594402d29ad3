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
    """Index of the first entry of ``x`` along ``dim`` equal to ``best``: the least index among the equal
    ones, by ``amin`` (the same index as argmax of the equality mask, about twice as fast along dim 0)."""
    n = x.shape[dim]
    shape = [1] * x.dim()
    shape[dim] = n
    index = torch.arange(n, dtype=torch.int32, device=x.device).view(shape)
    return torch.where(x == best.unsqueeze(dim), index, n).amin(dim).to(torch.int64)


def _top2_rows(sim: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best column index, best and second-best value of every row of an (R, C) tile, C a multiple of
    :data:`_GROUP` (padded with :data:`_LOW`).

    Two levels, because max-with-indices and topk are several times slower than a value-only ``amax`` on
    wide CPU rows: the maxima of groups of :data:`_GROUP` columns, the winning group (the first that holds
    the row's best), then the index inside it. The second-best value (with multiplicity, as ``topk(2)``
    gives it) is the best that is left once that one entry is removed: the larger of the winning group's
    maximum without it and the largest maximum of the other groups; both are ``amax`` after writing
    :data:`_LOW` over the removed entry (``topk`` on the small tensors cost ~4x more). Exact, ties included
    (a tied best gives second = best and the first column holding it)."""
    R, C = sim.shape
    n_groups = C // _GROUP
    groups = sim.view(R, n_groups, _GROUP)
    gmax = groups.amax(2)  # (R, G)
    best = gmax.amax(1)
    g = _first_max(gmax, best, 1)
    rows = torch.arange(R, device=sim.device)
    inside = groups.reshape(R * n_groups, _GROUP).index_select(0, rows * n_groups + g)  # (R, group), a copy
    j = _first_max(inside, best, 1)
    second = inside.scatter_(1, j[:, None], _LOW).amax(1)
    if n_groups > 1:
        second = torch.maximum(second, gmax.scatter_(1, g[:, None], _LOW).amax(1))
    return g * _GROUP + j, best, second


def _top2_cols(sim: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best row index, best and second-best value of every column of an (R, C) tile, R a multiple of
    :data:`_GROUP`: as :func:`_top2_rows`, grouping rows, so that nothing is transposed (a transposed copy
    of the tile cost more than the reductions). The winning group's (group, C) block is gathered
    row-major from the flat tile (a column-major gather touched a cache line per element)."""
    R, C = sim.shape
    n_groups = R // _GROUP
    groups = sim.view(n_groups, _GROUP, C)
    gmax = groups.amax(1)  # (G, C)
    best = gmax.amax(0)
    g = _first_max(gmax, best, 0)
    cols = torch.arange(C, device=sim.device)
    offsets = torch.arange(_GROUP, device=sim.device) * C
    flat = (g * (_GROUP * C) + cols)[None, :] + offsets[:, None]  # (group, C) offsets into the flat tile
    inside = sim.reshape(-1).index_select(0, flat.reshape(-1)).view(_GROUP, C)
    j = _first_max(inside, best, 0)
    second = inside.scatter_(0, j[None, :], _LOW).amax(0)
    if n_groups > 1:
        second = torch.maximum(second, gmax.scatter_(0, g[None, :], _LOW).amax(0))
    return g * _GROUP + j, best, second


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
    fa: torch.Tensor, fb: torch.Tensor, mode: str = "cosine", block: int = 1536
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Lowe-ratio matches in both directions from one pass over the similarity matrix fa · fbᵀ.

    The matrix is visited in (block × block) tiles, never whole. On 128×128 frames (~14k × 14k
    similarities) one torch thread takes ~0.6 of the time of full-width row strips (the tile's matmul and
    reductions stay in cache); two threads on a busy machine took about the same time either way. 1536
    (a whole number of groups) measured ~8 % below 2048 and 1024 at one thread (0.56–0.59 s against
    0.62–0.66 s for 14k × 14k); the matches do not depend on it.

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
    fb_t = fb.T.contiguous()  # (D, Nb): the tile products read it row-major (bit-identical, a little faster)
    # Each tile's similarities go into a buffer whose sides are rounded up to whole groups and whose padding
    # holds _LOW (written once per tile shape, at most four): no padded copy of each tile.
    buffers: dict[tuple[int, int], torch.Tensor] = {}
    for i in range(0, fa.shape[0], block):
        a = fa[i : i + block]
        row = empty(a.shape[0])
        for j in range(0, fb.shape[0], block):
            b_t = fb_t[:, j : j + block]
            r, c = a.shape[0], b_t.shape[1]
            if (r, c) not in buffers:  # keyed by the tile's own sides: the padding must never be stale
                shape = (-(-r // _GROUP) * _GROUP, -(-c // _GROUP) * _GROUP)
                buf = torch.empty(shape, dtype=fa.dtype, device=fa.device)
                buf[r:].fill_(_LOW)
                buf[:, c:].fill_(_LOW)
                buffers[r, c] = buf
            buf = buffers[r, c]
            torch.matmul(a, b_t, out=buf[:r, :c])
            cidx, cbest, csecond = (x[:c] for x in _top2_cols(buf))
            span = slice(j, j + c)
            merged = _merge((cols[0][span], cols[1][span], cols[2][span]), (cidx + i, cbest, csecond))
            for running, value in zip(cols, merged, strict=True):
                running[span] = value
            ridx, rbest, rsecond = _top2_rows(buf[:r])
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
