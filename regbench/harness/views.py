"""Point clouds drawn in three orthographic views (top, front, side), one row per state, to a PNG.

A figure is a grid: one row per :class:`Row` (e.g. the source at its initial pose, registered, at ground
truth), one column per view of :data:`VIEWS`. Every panel of a column shares its limits and each panel
has equal axis scales, so rows compare point for point. The pixel size depends only on the row count
(:func:`figure_pixels`): the layout is placed by hand, never by ``tight_layout`` or a tight bounding box,
whose result depends on the text drawn.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regbench.harness.plots import _pyplot

#: (name, the two coordinates drawn across and up): top looks down −z, front along +y, side along −x.
VIEWS: tuple[tuple[str, tuple[int, int]], ...] = (("top", (0, 1)), ("front", (0, 2)), ("side", (1, 2)))
_AXES = "xyz"

#: Pixel layout: one square cell per panel, a left margin for the row labels, a header for the title and
#: a right strip for the legend or the colour bar. Saved at DPI, so inches × DPI are exact pixels.
DPI = 100
CELL_PX = 500
LEFT_PX = 60
RIGHT_PX = 140
HEADER_PX = 80
FOOTER_PX = 20

#: Colours by cloud: the target and the (moved) source.
TARGET_COLOR = "#4c72b0"
SOURCE_COLOR = "#dd8452"
#: Under error colouring the target steps back to grey; the source carries the colour map.
TARGET_GREY = "#b0b0b0"
ERROR_CMAP = "viridis"


@dataclass(frozen=True)
class Layer:
    """One cloud in a panel: (N,3) points in metres, drawn in a flat ``color`` (named ``label`` in the
    legend), or by per-point ``values`` (N,) on the colour map, or in per-point RGB ``colors`` (N,3)."""

    points: np.ndarray
    color: str
    label: str
    values: np.ndarray | None = None
    colors: np.ndarray | None = None


@dataclass(frozen=True)
class Row:
    """One row of the figure: its label and layers, or a ``note`` drawn in place of empty panels."""

    label: str
    layers: Sequence[Layer] = ()
    note: str = ""


def figure_pixels(rows: int) -> tuple[int, int]:
    """(width, height) in pixels of a figure with ``rows`` rows."""
    return LEFT_PX + len(VIEWS) * CELL_PX + RIGHT_PX, HEADER_PX + rows * CELL_PX + FOOTER_PX


def draw_views(
    rows: Sequence[Row],
    path: Path,
    *,
    title: str,
    value_range: tuple[float, float] | None = None,
    value_label: str = "",
) -> Path:
    """Draw ``rows`` × :data:`VIEWS` to the PNG ``path`` (its size is :func:`figure_pixels`).

    ``value_range`` (vmin, vmax) colours layers that carry ``values`` with :data:`ERROR_CMAP` and draws a
    colour bar labelled ``value_label``; values above vmax saturate (the bar says so with an arrow).
    Without it the right strip holds the legend of the flat colours.
    """
    plt = _pyplot()
    width, height = figure_pixels(len(rows))
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    limits = _shared_limits(rows)
    norm = None
    if value_range is not None:
        from matplotlib.colors import Normalize

        norm = Normalize(*value_range, clip=False)
    mappable = None
    handles: dict[str, str] = {}  # legend label → flat colour
    for r, row in enumerate(rows):
        for c, (view, (i, j)) in enumerate(VIEWS):
            ax = fig.add_axes(_cell_rect(r, c, width, height))
            ax.set_xlim(*limits[c][0])
            ax.set_ylim(*limits[c][1])
            ax.set_aspect("equal", adjustable="box")
            # A scale bar instead of ticks: tick labels were most of the drawing time, and a column
            # shares its limits, so one bar (bottom row) sizes every panel above it.
            ax.set_xticks([])
            ax.set_yticks([])
            if r == 0:
                ax.set_title(f"{view} ({_AXES[i]} →, {_AXES[j]} ↑)", fontsize=11)
            if r == len(rows) - 1:
                _scale_bar(ax, limits[c][0])
            for layer in row.layers:
                pts = layer.points
                mark = {**_MARK, "s": marker_size(len(pts))}
                if layer.values is not None and norm is not None:
                    mappable = ax.scatter(
                        pts[:, i], pts[:, j], c=layer.values, cmap=ERROR_CMAP, norm=norm, **mark
                    )
                elif layer.colors is not None:
                    ax.scatter(pts[:, i], pts[:, j], c=layer.colors, **mark)
                else:
                    ax.scatter(pts[:, i], pts[:, j], color=layer.color, **mark)
                    handles[layer.label] = layer.color
            if row.note and not row.layers:
                ax.text(0.5, 0.5, row.note, ha="center", va="center", transform=ax.transAxes, fontsize=9)
        top = 1 - (HEADER_PX + (r + 0.5) * CELL_PX) / height
        fig.text(20 / width, top, row.label, rotation=90, ha="left", va="center", fontsize=10)
    fig.text(0.5, 1 - 12 / height, title, ha="center", va="top", fontsize=11, wrap=True)
    strip = (LEFT_PX + len(VIEWS) * CELL_PX) / width
    if mappable is not None:
        cax = fig.add_axes((strip + 20 / width, FOOTER_PX / height + 0.1, 18 / width, 0.7))
        bar = fig.colorbar(mappable, cax=cax, extend="max")
        bar.set_label(value_label, fontsize=9)
        bar.ax.tick_params(labelsize=7)
    if handles:
        from matplotlib.lines import Line2D

        proxies = [Line2D([], [], ls="", marker="o", ms=6, color=color) for color in handles.values()]
        fig.legend(
            proxies,
            list(handles),
            loc="upper left",
            bbox_to_anchor=(strip, 1 - HEADER_PX / height),
            fontsize=8,
            frameon=False,
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


#: Dots without edges (``rasterized`` would only add a compositing pass: Agg is raster already).
_MARK = {"marker": "o", "linewidths": 0}


def marker_size(n: int) -> float:
    """Dot area in pt² for a layer of ``n`` points: sparse clouds get bigger dots, so their colours show."""
    return float(np.clip(12_000 / max(n, 1), 1.0, 6.0))


def _scale_bar(ax: Any, xlim: tuple[float, float]) -> None:
    """A bar of a round length (1, 2 or 5 × 10^k m, about a fifth of the span) just under the panel, out
    of the points' way: x in data units, y in axes fractions."""
    span = xlim[1] - xlim[0]
    length = nice_length(span / 5)
    x0 = xlim[0] + 0.02 * span
    under = ax.get_xaxis_transform()
    ax.plot([x0, x0 + length], [-0.03, -0.03], transform=under, clip_on=False, color="black", lw=2.5)
    ax.text(x0 + length + 0.02 * span, -0.03, f"{length:g} m", transform=under, va="center", fontsize=9)


def nice_length(x: float) -> float:
    """The largest 1, 2 or 5 × 10^k not above ``x`` (> 0): the length of a scale bar."""
    k = math.floor(math.log10(x))
    return max(m * 10.0**k for m in (1, 2, 5) if m * 10.0**k <= x * (1 + 1e-12))


def _cell_rect(row: int, col: int, width: int, height: int) -> tuple[float, float, float, float]:
    """The axes rectangle (figure fractions) of one panel: its cell minus room for ticks and labels."""
    pad_left, pad_bottom, pad_right, pad_top = 14, 30, 14, 28
    x0 = LEFT_PX + col * CELL_PX + pad_left
    y_top = HEADER_PX + row * CELL_PX + pad_top
    w = CELL_PX - pad_left - pad_right
    h = CELL_PX - pad_top - pad_bottom
    return x0 / width, 1 - (y_top + h) / height, w / width, h / height


def _shared_limits(rows: Sequence[Row]) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    """Per view: square (x, y) limits holding every layer of every row, 4 % padded (equal scales)."""
    layers = [layer.points for row in rows for layer in row.layers if len(layer.points)]
    pts = np.concatenate(layers) if layers else np.zeros((1, 3))
    out = []
    for _, (i, j) in VIEWS:
        lo = pts[:, [i, j]].min(axis=0)
        hi = pts[:, [i, j]].max(axis=0)
        centre = (lo + hi) / 2
        half = max(float((hi - lo).max()) / 2 * 1.04, 1e-6)  # a flat or single-point cloud still gets a box
        out.append(((centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)))
    return out


def subsample_points(points: np.ndarray, max_points: int, *, seed: int = 0) -> np.ndarray:
    """Indices of at most ``max_points`` rows of (N,3) ``points``, in order, drawn with a fixed seed, so a
    figure is the same every time it is drawn."""
    n = len(points)
    if n <= max_points:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_points, replace=False))
