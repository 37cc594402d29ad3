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

from regbench.harness.report.plots import _pyplot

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
    Without it the right strip holds the legend of the flat colours. Panels carry no ticks: the bottom
    row has a scale bar per column instead (a column shares its limits).
    """
    plt = _pyplot()
    width, height = figure_pixels(len(rows))
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    # One axes in pixel coordinates (y down) holds every panel: nine matplotlib axes, each with its own
    # ticks and spines, took most of the drawing time.
    canvas = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    canvas.set_xlim(0, width)
    canvas.set_ylim(height, 0)
    canvas.axis("off")
    limits = _shared_limits(rows)
    norm = None
    if value_range is not None:
        from matplotlib.colors import Normalize

        norm = Normalize(*value_range, clip=False)
    mappable = None
    handles: dict[str, str] = {}  # legend label → flat colour
    for r, row in enumerate(rows):
        for c, (view, (i, j)) in enumerate(VIEWS):
            x0, y0 = panel_origin(r, c)
            canvas.add_patch(_frame(x0, y0))
            if r == 0:
                label = f"{view} ({_AXES[i]} →, {_AXES[j]} ↑)"
                canvas.text(x0 + PANEL_PX / 2, y0 - 6, label, ha="center", va="bottom", fontsize=11)
            if r == len(rows) - 1:
                _scale_bar(canvas, x0, y0, limits[c][0])
            if row.note and not row.layers:
                centre = (x0 + PANEL_PX / 2, y0 + PANEL_PX / 2)
                canvas.text(*centre, row.note, ha="center", va="center", fontsize=9)
        for layer in row.layers:
            # One scatter per layer and row: its three projections side by side, in pixels.
            uv = np.concatenate([_to_pixels(layer.points, r, c, limits[c]) for c in range(len(VIEWS))])
            mark = {**_MARK, "s": marker_size(len(layer.points))}
            if layer.values is not None and norm is not None:
                values = np.tile(layer.values, len(VIEWS))
                mappable = canvas.scatter(*uv.T, c=values, cmap=ERROR_CMAP, norm=norm, **mark)
            elif layer.colors is not None:
                canvas.scatter(*uv.T, c=np.tile(layer.colors, (len(VIEWS), 1)), **mark)
            else:
                canvas.scatter(*uv.T, color=layer.color, **mark)
                handles[layer.label] = layer.color
        middle = HEADER_PX + (r + 0.5) * CELL_PX
        canvas.text(20, middle, row.label, rotation=90, ha="left", va="center", fontsize=10)
    canvas.text(width / 2, 12, title, ha="center", va="top", fontsize=11)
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
    # zlib level 1: half the encoding time of the default 6 (the larger share of a figure's time once
    # drawn), for about 12 % more bytes.
    fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return path


#: Dots without edges (``rasterized`` would only add a compositing pass: Agg is raster already).
_MARK = {"marker": "o", "linewidths": 0}

#: A panel is a square of PANEL_PX in its cell: room above for the column title, below for the scale bar.
PAD_TOP_PX, PAD_BOTTOM_PX = 28, 30
PANEL_PX = CELL_PX - PAD_TOP_PX - PAD_BOTTOM_PX


def marker_size(n: int) -> float:
    """Dot area in pt² for a layer of ``n`` points: sparse clouds get bigger dots, so their colours show."""
    return float(np.clip(12_000 / max(n, 1), 1.0, 6.0))


def panel_origin(row: int, col: int) -> tuple[float, float]:
    """Pixel position (x right, y down) of the top-left corner of a panel."""
    return LEFT_PX + col * CELL_PX + (CELL_PX - PANEL_PX) / 2, HEADER_PX + row * CELL_PX + PAD_TOP_PX


def _to_pixels(
    points: np.ndarray, row: int, col: int, limits: tuple[tuple[float, float], tuple[float, float]]
) -> np.ndarray:
    """(N,2) pixel positions of (N,3) points in one panel: its view's two coordinates, y drawn up."""
    (u0, u1), (v0, v1) = limits
    i, j = VIEWS[col][1]
    x0, y0 = panel_origin(row, col)
    u = x0 + (points[:, i] - u0) / (u1 - u0) * PANEL_PX
    v = y0 + PANEL_PX - (points[:, j] - v0) / (v1 - v0) * PANEL_PX
    return np.column_stack([u, v])


def _frame(x0: float, y0: float) -> Any:
    from matplotlib.patches import Rectangle

    return Rectangle((x0, y0), PANEL_PX, PANEL_PX, fill=False, lw=0.8, ec="black")


def _scale_bar(canvas: Any, x0: float, y0: float, xlim: tuple[float, float]) -> None:
    """A bar of a round length (1, 2 or 5 × 10^k m, about a fifth of the span) just under a panel."""
    span = xlim[1] - xlim[0]
    length = nice_length(span / 5)
    start, end = x0 + 0.02 * PANEL_PX, x0 + 0.02 * PANEL_PX + length / span * PANEL_PX
    y = y0 + PANEL_PX + PAD_BOTTOM_PX / 2
    canvas.plot([start, end], [y, y], color="black", lw=2.5)
    canvas.text(end + 8, y, f"{length:g} m", va="center", fontsize=9)


def nice_length(x: float) -> float:
    """The largest 1, 2 or 5 × 10^k not above ``x`` (> 0): the length of a scale bar."""
    k = math.floor(math.log10(x))
    return max(m * 10.0**k for m in (1, 2, 5) if m * 10.0**k <= x * (1 + 1e-12))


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
