"""Cleaning scores against ground-truth classes (seed 002 §6.1.2), and the ablation table.

Positive = primary. TP: primary kept; FP: noise kept; FN: primary dropped; TN: noise dropped.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

_EPS = 1e-12

#: Score names, in table order. ``noise_kept`` is the noise ratio of the kept set, FP / (TP + FP);
#: ``noise_raw`` the same before cleaning; ``noise_removal`` the seed's "NR", TN / (TN + FP).
SCORES = ("kept", "iou", "precision", "recall", "noise_kept", "noise_raw", "noise_removal")


def cleaning_scores(keep: np.ndarray, primary: np.ndarray) -> dict[str, float]:
    """IoU, precision, recall, noise ratios and kept fraction of a cleaning; (N,) bool arrays."""
    keep, primary = np.asarray(keep, dtype=bool), np.asarray(primary, dtype=bool)
    if keep.shape != primary.shape:
        raise ValueError(f"keep {keep.shape} and primary {primary.shape} differ in shape")
    tp = float(np.count_nonzero(keep & primary))
    fp = float(np.count_nonzero(keep & ~primary))
    fn = float(np.count_nonzero(~keep & primary))
    tn = float(np.count_nonzero(~keep & ~primary))
    n = max(len(keep), 1)
    return {
        "kept": (tp + fp) / n,
        "iou": tp / (tp + fp + fn + _EPS),
        "precision": tp / (tp + fp + _EPS),
        "recall": tp / (tp + fn + _EPS),
        "noise_kept": fp / (tp + fp + _EPS),
        "noise_raw": (fp + tn) / n,
        "noise_removal": tn / (tn + fp + _EPS),
    }


def ablation_table(rows: Iterable[Mapping[str, object]], *, by: str = "variant") -> list[dict[str, object]]:
    """Mean of each score per ``by`` value (in first-seen order), with the number of clouds ``n``."""
    groups: dict[object, list[Mapping[str, object]]] = {}
    for row in rows:
        groups.setdefault(row[by], []).append(row)
    out = []
    for key, members in groups.items():
        entry: dict[str, object] = {by: key, "n": len(members)}
        for name in SCORES:
            values = [float(m[name]) for m in members if name in m]  # type: ignore[arg-type]
            entry[name] = float(np.mean(values)) if values else float("nan")
        out.append(entry)
    return out


def markdown_table(rows: list[dict[str, object]]) -> str:
    """A Markdown table of :func:`ablation_table` rows (scores as percentages)."""
    if not rows:
        return ""
    cols = list(rows[0])
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        cells = [f"{100 * v:.1f}%" if c in SCORES else str(v) for c, v in r.items()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
