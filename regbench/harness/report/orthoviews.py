"""Orthophotos of a pair on one ground grid, and their figure: ``regbench show``'s panel set for SfM pairs.

:func:`pair_orthophotos` renders the target and the source at each pose (``T_init``, ``T_est``,
``T_gt``, all in the target's frame) with :func:`regbench.orthophoto.orthophoto`, on one
:class:`~regbench.orthophoto.OrthoGrid` of the target's ground frame, with one height prior (the
target's h_max), so the pictures compare pixel for pixel. :func:`draw_orthophotos` draws them: the top row
holds the orthophotos (target, source unregistered, source registered), the bottom row the height
difference h(source) − h(target) at ground truth, unregistered and registered, on one diverging colour
scale in metres. The figure's pixel size is fixed (:func:`ortho_figure_pixels`).

The ground frame is :func:`map_ground_frame`: seed 002's ground plane (RANSAC + PCA refinement,
:func:`regbench.cleaning.ground_frame`) with the map kept north-up (x = world x on the plane, not the
seed's horizontal principal axis, which is arbitrary on a square site); where no plane is found it falls
back to :func:`provisional_ground_frame` (a PCA plane of the lowest points along world z).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regbench.geometry import transform_points
from regbench.harness.report.plots import _pyplot
from regbench.harness.report.views import CELL_PX, DPI, FOOTER_PX, HEADER_PX, LEFT_PX, RIGHT_PX, nice_length
from regbench.imagequality import psnr, ssim
from regbench.orthophoto import H_MAX_PERCENTILE, OrthoGrid, Orthophoto, mean_spacing, orthophoto

#: Fraction of the points, lowest along the up axis, that the stand-in ground plane is fitted to.
LOW_FRACTION = 0.3
#: Orthophoto pixels across the grid's larger side at most (a panel is ~440 px wide).
MAX_RASTER_PX = 400
#: The height-difference scale runs to ± this percentile of |Δh| of the registered source (else the
#: ground-truth one, else the unregistered one); larger differences saturate.
DIFF_PERCENTILE = 95.0
DIFF_CMAP = "RdBu_r"
#: Colour map of the height pseudo-colour given to clouds without colours.
HEIGHT_CMAP = "terrain"
JITTER_SEED = 0
_PAD_TOP, _PAD_BOTTOM = 28, 30
_PANEL = CELL_PX - _PAD_TOP - _PAD_BOTTOM
_COLS, _ROWS = 3, 2


def provisional_ground_frame(points: np.ndarray, up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """A 4×4 world → ground transform (z up, h = local z) for clouds whose world ``up`` axis is known.

    A stand-in, not seed 002's RANSAC estimator: the plane is the least-squares (PCA) plane of the
    :data:`LOW_FRACTION` of the (N,3) points lowest along ``up``, its normal turned to ``up``. x is world
    x projected onto the plane (world y if x is nearly normal to it), so maps stay north-up as the data
    are (seed 002's horizontal principal axis is arbitrary on a square site); y = z × x; the origin is the
    points' centroid projected onto the plane.
    """
    pts = np.asarray(points, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    along = pts @ u
    low = pts[along <= np.quantile(along, LOW_FRACTION)]
    centre = low.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((low - centre).T))
    z = vecs[:, 0] if vecs[:, 0] @ u > 0 else -vecs[:, 0]  # the smallest-variance axis, upward
    axis = np.eye(3)[0] if abs(z[0]) < 0.9 else np.eye(3)[1]
    x = axis - (axis @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    origin = pts.mean(axis=0) - ((pts.mean(axis=0) - centre) @ z) * z
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ origin
    return T


def map_ground_frame(points: np.ndarray, *, seed: int = 0) -> np.ndarray:
    """A 4×4 world → ground transform for the (N,3) ``points`` (metres): the plane and upward normal of
    :func:`regbench.cleaning.ground_frame` (seeded, so a figure repeats), x = world x projected onto the
    plane (world y if x is nearly normal to it), y = z × x, origin the centroid projected onto the plane."""
    from regbench.cleaning import ground_frame

    pts = np.asarray(points, dtype=np.float64)
    frame = ground_frame(pts, rng=np.random.default_rng(seed))
    if not frame.fitted:
        return provisional_ground_frame(pts)
    z = np.asarray(frame.normal, dtype=np.float64)
    axis = np.eye(3)[0] if abs(z[0]) < 0.9 else np.eye(3)[1]
    x = axis - (axis @ z) * z
    x /= np.linalg.norm(x)
    R = np.vstack([x, np.cross(z, x), z])
    centroid = pts.mean(axis=0)
    origin = centroid - (centroid @ z + frame.offset) * z  # n·p + d = 0 on the plane
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ origin
    return T


@dataclass(frozen=True)
class PairOrthophotos:
    """The target's orthophoto and the source's at each pose name (None where the pose is missing), on
    one ``grid``; ``pseudo`` is True when the colours are the height pseudo-colour."""

    target: Orthophoto
    source: Mapping[str, Orthophoto | None]
    grid: OrthoGrid
    pseudo: bool

    def similarity(self, pose: str) -> tuple[float, float] | None:
        """(PSNR dB, SSIM) of the source's orthophoto at ``pose`` against the target's, over the pixels
        both footprints hold: a qualitative aid (seed 002 reports them between orthophotos)."""
        moved = self.source.get(pose)
        if moved is None:
            return None
        both = moved.mask & self.target.mask
        if not both.any():
            return None
        a, b = moved.image, self.target.image
        return psnr(a, b, mask=both), ssim(a, b, mask=both)

    def height_difference(self, pose: str) -> np.ndarray | None:
        """(H,W) h(source at ``pose``) − h(target) in metres; NaN where either is not covered."""
        moved = self.source.get(pose)
        return None if moved is None else moved.height - self.target.height


def pair_orthophotos(
    source: np.ndarray,
    target: np.ndarray,
    poses: Mapping[str, np.ndarray | None],
    *,
    source_colors: np.ndarray | None = None,
    target_colors: np.ndarray | None = None,
    T_ground_world: np.ndarray | None = None,
    passes: int = 8,
) -> PairOrthophotos:
    """Orthophotos of (M,3) ``target`` and of (N,3) ``source`` moved by each 4×4 pose (target ← source)
    on one grid of the target's ground frame (default: :func:`map_ground_frame` of the target).

    Both clouds' colours (N,3) / (M,3) in [0, 1] are used when both are given; otherwise every cloud is
    pseudo-coloured by its height in the target's ground frame (:data:`HEIGHT_CMAP`, one range taken from
    the target), so misplaced heights show in the pictures too. The grid covers every cloud drawn, at the
    target's mean point spacing or coarser (at most :data:`MAX_RASTER_PX` pixels a side).
    """
    T = map_ground_frame(target) if T_ground_world is None else T_ground_world
    moved = {name: None if P is None else transform_points(P, source) for name, P in poses.items()}
    local_t = transform_points(T, target)
    locals_s = {name: None if p is None else transform_points(T, p) for name, p in moved.items()}
    xy = np.vstack([local_t[:, :2], *(p[:, :2] for p in locals_s.values() if p is not None)])
    span = float((xy.max(axis=0) - xy.min(axis=0)).max())
    grid = OrthoGrid.covering(xy, max(mean_spacing(target), span / MAX_RASTER_PX))
    pseudo = source_colors is None or target_colors is None
    lo, hi = np.percentile(local_t[:, 2], [1.0, 99.0])
    h_max = float(np.percentile(local_t[:, 2], H_MAX_PERCENTILE))  # one height prior for every cloud

    def colours(local: np.ndarray, given: np.ndarray | None) -> np.ndarray:
        if not pseudo and given is not None:
            return given
        from matplotlib import colormaps

        return colormaps[HEIGHT_CMAP](np.clip((local[:, 2] - lo) / max(hi - lo, 1e-9), 0, 1))[:, :3]

    def render(points: np.ndarray, local: np.ndarray, given: np.ndarray | None) -> Orthophoto:
        return orthophoto(
            points, colours(local, given), T, grid=grid, passes=passes, rng=JITTER_SEED, h_max=h_max
        )

    target_ortho = render(target, local_t, target_colors)
    sources = {
        name: None if p is None else render(p, locals_s[name], source_colors) for name, p in moved.items()
    }
    return PairOrthophotos(target_ortho, sources, grid, pseudo)


@dataclass(frozen=True)
class Panel:
    """One panel: an orthophoto, or a height difference (H,W) m, or a ``note`` in its place."""

    label: str
    ortho: Orthophoto | None = None
    diff: np.ndarray | None = None
    note: str = ""


def ortho_figure_pixels() -> tuple[int, int]:
    """(width, height) in pixels of the orthophoto figure: 3 × 2 cells, the three-view figure's margins."""
    return LEFT_PX + _COLS * CELL_PX + RIGHT_PX, HEADER_PX + _ROWS * CELL_PX + FOOTER_PX


def diff_limit(diffs: Sequence[np.ndarray | None]) -> float:
    """Half-range (m) of the height-difference colour scale: :data:`DIFF_PERCENTILE` of |Δh| of the first
    difference map with a finite value (≥ 1 mm)."""
    for d in diffs:
        if d is not None and np.isfinite(d).any():
            return max(float(np.percentile(np.abs(d[np.isfinite(d)]), DIFF_PERCENTILE)), 1e-3)
    return 1.0


def draw_orthophotos(
    rows: Sequence[Sequence[Panel]],
    row_labels: Sequence[str],
    grid: OrthoGrid,
    path: Path,
    *,
    title: str,
    diff_range: float,
) -> Path:
    """Draw 2 rows × 3 :class:`Panel` to the PNG ``path`` (size :func:`ortho_figure_pixels`): images on
    the grid's extent with north up, differences on :data:`DIFF_CMAP` over ±``diff_range`` m with a colour
    bar, a scale bar under each bottom panel."""
    plt = _pyplot()
    from matplotlib.colors import Normalize

    width, height = ortho_figure_pixels()
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    norm = Normalize(-diff_range, diff_range)
    mappable: Any = None
    x_min, x_max, y_min, y_max = grid.extent
    # A square window centred on the grid: the panel is square, so one metre spans the same pixels on
    # both axes whatever the grid's shape.
    half = max(x_max - x_min, y_max - y_min) / 2
    cx, cy = (x_min + x_max) / 2, (y_min + y_max) / 2
    for r, row in enumerate(rows):
        for c, panel in enumerate(row):
            x0 = LEFT_PX + c * CELL_PX + (CELL_PX - _PANEL) / 2
            y0 = HEADER_PX + r * CELL_PX + _PAD_TOP
            ax = fig.add_axes((x0 / width, 1 - (y0 + _PANEL) / height, _PANEL / width, _PANEL / height))
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_facecolor("#f2f2f2")
            ax.set_title(panel.label, fontsize=10)
            if panel.ortho is not None:
                rgba = np.dstack([panel.ortho.image, panel.ortho.mask.astype(float)])
                ax.imshow(rgba, extent=grid.extent, interpolation="nearest")
            elif panel.diff is not None:
                masked = np.ma.masked_invalid(panel.diff)
                mappable = ax.imshow(
                    masked, extent=grid.extent, cmap=DIFF_CMAP, norm=norm, interpolation="nearest"
                )
            else:
                ax.text(0.5, 0.5, panel.note, ha="center", va="center", fontsize=9, transform=ax.transAxes)
            ax.set_xlim(cx - half, cx + half)
            ax.set_ylim(cy - half, cy + half)
            ax.set_aspect("auto")  # square limits in a square panel: equal scales already
            if r == len(rows) - 1:
                _scale_bar(fig, x0, y0 + _PANEL, 2 * half, width, height)
        middle = HEADER_PX + (r + 0.5) * CELL_PX
        fig.text(20 / width, 1 - middle / height, row_labels[r], rotation=90, ha="left", va="center")
    fig.text(0.5, 1 - 12 / height, title, ha="center", va="top", fontsize=11)
    if mappable is not None:
        strip = (LEFT_PX + _COLS * CELL_PX) / width
        cax = fig.add_axes((strip + 20 / width, FOOTER_PX / height + 0.05, 18 / width, 0.4))
        bar = fig.colorbar(mappable, cax=cax, extend="both")
        bar.set_label("h(source) − h(target) (m)", fontsize=9)
        bar.ax.tick_params(labelsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return path


def _scale_bar(fig: Any, x0: float, bottom: float, span_x: float, width: int, height: int) -> None:
    """A bar of a round length (about a fifth of the panel's x span) under the panel at pixel x0."""
    length = nice_length(span_x / 5)
    end = x0 + 0.02 * _PANEL + length / span_x * _PANEL
    y = 1 - (bottom + _PAD_BOTTOM / 2) / height
    fig.add_artist(_line((x0 + 0.02 * _PANEL) / width, end / width, y))
    fig.text(end / width + 8 / width, y, f"{length:g} m", va="center", fontsize=9)


def _line(x_start: float, x_end: float, y: float) -> Any:
    from matplotlib.lines import Line2D

    return Line2D([x_start, x_end], [y, y], color="black", lw=2.5)
