"""Plots people would rather look at than read (matplotlib, PNG and SVG, headless)."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # headless: no display here or in CI
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out_dir: Path, stem: str) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}.png", out_dir / f"{stem}.svg"]
    for p in paths:
        # The callers lay the figure out (tight_layout) once; bbox_inches="tight" would draw it twice more.
        fig.savefig(p, dpi=130)
    return paths


def plot_success_curves(curves: pd.DataFrame, out_dir: Path, *, title: str = "") -> list[Path]:
    """Success rate vs magnitude: one panel per axis (both signs in it), one line per registrar.

    ``curves`` has columns registrar, axis (``rx+``, ``tz-``, ``rotation``…), magnitude, unit, success.
    """
    plt = _pyplot()
    fig = success_curves_figure(curves, title=title)
    paths = _save(fig, out_dir, "success_vs_magnitude")
    plt.close(fig)
    return paths


#: Tick labels of the magnitude axis: their font size (points) and the least gap between two (points).
_TICK_FONT = 7.0
_TICK_GAP = 4.0


def success_curves_figure(curves: pd.DataFrame, *, title: str = ""):
    """The figure of :func:`plot_success_curves`, laid out (the caller saves and closes it).

    On a log axis every swept magnitude is a tick, but only those that fit are labelled
    (:func:`_spaced_labels`): after bisection the magnitudes crowd around each breakdown value
    (8, 8.125, 8.25, 8.5, 9 …), and labelling them all made the labels run into each other."""
    plt = _pyplot()
    curves = curves.assign(panel=curves["axis"].str.rstrip("+-"), sign=curves["axis"].str[-1])
    panels = list(dict.fromkeys(curves["panel"]))
    cols = min(3, len(panels))
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    colors = {r: f"C{k}" for k, r in enumerate(dict.fromkeys(curves["registrar"]))}
    for ax, panel in zip(axes.ravel(), panels, strict=False):
        part = curves[curves["panel"] == panel]
        for (reg, sign), line in part.groupby(["registrar", "sign"], sort=False):
            line = line.sort_values("magnitude")
            style = "--" if sign == "-" else "-"
            label = f"{reg} ({sign})" if sign in "+-" else reg
            ax.plot(
                line["magnitude"],
                100 * line["success"],
                style,
                marker="o",
                ms=3,
                color=colors[reg],
                label=label,
            )
        ax.axhline(50, color="0.6", lw=0.8, ls=":")
        ax.set_title(panel)
        ax.set_xlabel(f"magnitude ({part['unit'].iloc[0]})")
        ax.set_ylabel("success (%)")
        ax.set_ylim(-3, 103)
        logged = part["unit"].iloc[0] in ("scale", "deg") and (part["magnitude"] > 0).all()
        if logged:
            ax.set_xscale("log")
            # Ticks at the swept magnitudes themselves (log axes' default minor labels, 2×10¹, 3×10¹…,
            # run into each other over one decade): all as minor ticks, labelled ones chosen below.
            ax.set_xticks(sorted(part["magnitude"].unique()), minor=True)
            ax.xaxis.set_minor_formatter("")
            ax.tick_params(axis="x", labelsize=_TICK_FONT)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(panels) :]:
        ax.axis("off")
    if title:
        fig.suptitle(f"success: {title}", fontsize=9)
    fig.tight_layout()
    for ax, panel in zip(axes.ravel(), panels, strict=False):
        if ax.get_xscale() == "log":  # the labels that fit, now that the axes' widths are known
            part = curves[curves["panel"] == panel]
            shared = part.groupby("magnitude")["axis"].count()  # the coarse grid is on every curve
            width_pt = ax.get_window_extent().width * 72.0 / fig.dpi
            ax.set_xticks(_spaced_labels(shared.to_dict(), ax.get_xlim(), width_pt))
            ax.xaxis.set_major_formatter("{x:g}")
    return fig


def _spaced_labels(values: dict[float, int], limits: tuple[float, float], width_pt: float) -> list[float]:
    """The magnitudes to label on a log axis ``limits`` wide over ``width_pt`` points, from ``values``
    (magnitude → how many records / curves have it): the most shared first (the coarse grid is on
    every curve, a bisection step on one), then the roundest (fewest significant digits: 12 before
    8.125), each kept only if its label leaves ``_TICK_GAP`` points to every label kept before it.

    A label's width is estimated as 0.62 em per character of ``{x:g}`` (DejaVu Sans' digits are
    0.64 em, the point 0.32 em)."""
    lo, hi = (math.log10(v) for v in limits)

    def at(v: float) -> float:  # the label's centre, in points from the axis' left end
        return (math.log10(v) - lo) / (hi - lo) * width_pt

    def half(v: float) -> float:
        return 0.5 * 0.62 * _TICK_FONT * len(f"{v:g}")

    def digits(v: float) -> int:
        return len(f"{v:g}".replace(".", "").replace("-", "").strip("0"))

    kept: list[float] = []
    for v in sorted(values, key=lambda v: (-values[v], digits(v), v)):
        if all(abs(at(v) - at(k)) >= half(v) + half(k) + _TICK_GAP for k in kept):
            kept.append(v)
    return sorted(kept)


def plot_breakdown_bars(breakdown: pd.DataFrame, curves: pd.DataFrame, out_dir: Path) -> list[Path]:
    """Breakdown magnitude per curve as grouped bars: one panel per unit, one bar per registrar.

    ``breakdown`` is :func:`regbench.harness.stats.sweep.breakdown_rows`' table (registrar, axis, breakdown,
    unit, finished); ``curves`` its curves (the magnitudes run). A finished curve that never fell below
    50% is drawn hatched up to the largest magnitude run (its breakdown lies beyond it); an unfinished
    curve gets no bar, only a "?" (its crossing is not known yet).
    """
    plt = _pyplot()
    units = list(dict.fromkeys(breakdown["unit"]))
    per_panel = max(4.2, 1.5 + 0.9 * breakdown["axis"].nunique() / len(units))
    fig, axes = plt.subplots(1, len(units), figsize=(per_panel * len(units), 3.4), squeeze=False)
    labels = list(dict.fromkeys(breakdown["registrar"]))
    colors = {r: f"C{k}" for k, r in enumerate(labels)}
    width = 0.8 / max(1, len(labels))
    reached = curves.groupby(["registrar", "axis"])["magnitude"].max() if not curves.empty else {}
    for ax, unit in zip(axes.ravel(), units, strict=True):
        part = breakdown[breakdown["unit"] == unit]
        names = list(dict.fromkeys(part["axis"]))
        for k, reg in enumerate(labels):
            for j, name in enumerate(names):
                row = part[(part["registrar"] == reg) & (part["axis"] == name)]
                if row.empty:
                    continue
                x = j + (k - (len(labels) - 1) / 2) * width
                value, finished = float(row["breakdown"].iloc[0]), bool(row["finished"].iloc[0])
                if finished and value == value:  # a crossing found
                    ax.bar(x, value, width, color=colors[reg], label=reg if j == 0 else None)
                elif finished:  # never failed within the grid: beyond the largest magnitude run
                    top = float(reached.get((reg, name), 0.0)) if len(reached) else 0.0
                    ax.bar(
                        x,
                        top,
                        width,
                        color="none",
                        edgecolor=colors[reg],
                        hatch="//",
                        label=reg if j == 0 else None,
                    )
                    ax.text(x, top, "≥", ha="center", va="bottom", fontsize=7)
                else:
                    ax.text(x, 0, "?", ha="center", va="bottom", fontsize=8, color=colors[reg])
        ax.set_xticks(range(len(names)), names)
        ax.set_ylim(0, None)
        ax.margins(y=0.12)  # room for the "≥" marks above the tallest bar
        ax.set_ylabel(f"breakdown ({unit})")
        ax.set_title(f"50% breakdown ({unit})", fontsize=9)
        ax.grid(True, axis="y", lw=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    paths = _save(fig, out_dir, "breakdown_bars")
    plt.close(fig)
    return paths


def plot_success_bars(summary: pd.DataFrame, out_dir: Path, *, title: str = "") -> list[Path]:
    """Success rate per summary row as horizontal bars (row label: the key columns that vary), with
    the interval as whiskers where the summary has ``success_lo`` / ``success_hi``."""
    plt = _pyplot()
    keys = [c for c in ("run", "registrar", "dataset", "cell", "preprocess") if c in summary.columns]
    keys = [c for c in keys if summary[c].nunique() > 1] or keys[:1]
    names = [" / ".join(str(v) for v in row) for row in summary[keys].itertuples(index=False)]
    values = 100 * pd.to_numeric(summary["success"], errors="coerce").fillna(0.0).to_numpy()
    fig, ax = plt.subplots(figsize=(7, 0.9 + 0.32 * len(names)))
    y = list(range(len(names)))[::-1]
    error = None
    if {"success_lo", "success_hi"} <= set(summary.columns):
        lo = 100 * pd.to_numeric(summary["success_lo"], errors="coerce").to_numpy()
        hi = 100 * pd.to_numeric(summary["success_hi"], errors="coerce").to_numpy()
        error = [(values - lo).clip(min=0), (hi - values).clip(min=0)]
    ax.barh(y, values, xerr=error, color="C0", capsize=3)
    ax.set_yticks(y, names, fontsize=8)
    ax.set_xlim(0, 105)
    ax.set_xlabel("success (%)")
    ax.grid(True, axis="x", lw=0.3)
    if title:
        ax.set_title(f"success: {title}", fontsize=9)
    fig.tight_layout()
    paths = _save(fig, out_dir, "success_bars")
    plt.close(fig)
    return paths


def plot_point_counts(wide: pd.DataFrame, out_dir: Path) -> list[Path]:
    """Median registration time and rotation error vs point count, log-log, one line per registrar."""
    plt = _pyplot()
    ok = wide[(wide["status"] == "ok") & wide["cell"].str.startswith("points=")].copy()
    if ok.empty:
        return []
    ok["points"] = ok["cell"].str.split("=").str[1].astype(int)
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    for reg, part in ok.groupby("registrar_label", sort=False):
        med = part.groupby("points")[["time_register_s", "rre_deg"]].median()
        a.loglog(med.index, med["time_register_s"], marker="o", label=reg)
        b.loglog(med.index, med["rre_deg"].clip(lower=1e-6), marker="o", label=reg)
    a.set(xlabel="points per cloud", ylabel="median time (s)", title="time vs point count")
    b.set(xlabel="points per cloud", ylabel="median rotation error (°)", title="error vs point count")
    for ax in (a, b):
        ax.legend(fontsize=7)
        ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    paths = _save(fig, out_dir, "time_error_vs_points")
    plt.close(fig)
    return paths


def plot_training_curves(
    history: list[dict],
    path: Path,
    *,
    title: str = "",
    best_epoch: int | None = None,
    splits: list[dict] | None = None,
) -> Path:
    """Training and validation loss (log scale) and validation pose error per epoch, to one PNG.

    Epoch 0 is the untrained network; ``best_epoch`` (the kept checkpoint) is marked. ``splits`` lists
    the validation splits when a resumed session changed it, each ``{"first_epoch": E, "untrained":
    {"val_pose_error": …}, "resumed_checkpoint": {…} or None}``: validation curves break at each change
    (numbers from two splits are not comparable), the untrained level is drawn per split, and the resumed
    checkpoint's re-measurement is a hollow marker just before the split's first epoch.
    """
    plt = _pyplot()
    frame = pd.DataFrame(history)
    fig, (ax_loss, ax_pose) = plt.subplots(1, 2, figsize=(9, 3.4))
    trained = frame[frame["epoch"] > 0]
    ax_loss.plot(trained["epoch"], trained["train_loss"], "o-", ms=3, label="train")
    levels = splits or [{"first_epoch": 0, "untrained": {"val_pose_error": frame["val_pose_error"].iloc[0]}}]
    last = int(frame["epoch"].max())
    for k, split in enumerate(levels):
        first = int(split["first_epoch"])
        end = int(levels[k + 1]["first_epoch"]) - 1 if k + 1 < len(levels) else last
        part = frame[(frame["epoch"] >= first) & (frame["epoch"] <= end)]
        ax_loss.plot(
            part["epoch"], part["val_loss"], "s-", ms=3, color="C1", label=None if k else "validation"
        )
        ax_pose.plot(part["epoch"], part["val_pose_error"], "s-", ms=3, color="C1")
        start = first - 0.5 if k else 0
        ax_pose.hlines(
            split["untrained"]["val_pose_error"],
            start,
            max(end, start + 0.5),
            color="0.5",
            ls=":",
            label=None if k else "untrained",
        )
        if k:
            ax_pose.axvline(
                start, color="0.3", ls="-.", lw=1, label="new validation split" if k == 1 else None
            )
            resumed = split.get("resumed_checkpoint")
            if resumed:
                ax_pose.plot(
                    [start],
                    [resumed["val_pose_error"]],
                    "o",
                    mfc="none",
                    color="C1",
                    label="resumed checkpoint, re-measured" if k == 1 else None,
                )
    ax_loss.set_yscale("log")
    # Plain numbers, not 1.1 × 10⁰: a loss curve seldom spans a decade, so matplotlib labels minor ticks.
    from matplotlib.ticker import LogFormatter

    ax_loss.yaxis.set_major_formatter(LogFormatter(labelOnlyBase=False))
    ax_loss.yaxis.set_minor_formatter(LogFormatter(labelOnlyBase=False))
    ax_loss.set_xlabel("epoch (0 = untrained)")
    ax_loss.set_ylabel("loss")
    ax_loss.legend()
    if best_epoch is not None:
        ax_pose.axvline(best_epoch, color="C2", ls="--", lw=1, label=f"kept: epoch {best_epoch}")
    ax_pose.legend()
    ax_pose.set_xlabel("epoch (0 = untrained)")
    ax_pose.set_ylabel("validation ‖G·igt − I‖²_F")
    for ax in (ax_loss, ax_pose):
        ax.grid(alpha=0.3)
        ax.xaxis.get_major_locator().set_params(integer=True)
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
