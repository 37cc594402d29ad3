"""``regbench show``: pictures of a run's pair before and after registration, and previews of one cloud.

:func:`show_run` rebuilds a pair of a finished run as each registrar received it
(:mod:`regbench.harness.run.replay`) and draws every matching record with each of :data:`PANEL_SETS`.
:func:`preview_cloud` draws one cloud, before and after a preprocessing pipeline. Everything is drawn
headless (matplotlib Agg) at a fixed pixel size (:func:`regbench.harness.report.views.figure_pixels`), from a
fixed-seed subsample of at most ``max_points`` points per cloud, so the same call writes the same PNGs.
"""

from __future__ import annotations

import difflib
import logging
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from regbench.errors import ConfigError, RegbenchError
from regbench.geometry import nn_tree, transform_points
from regbench.harness.report.views import (
    SOURCE_COLOR,
    TARGET_COLOR,
    TARGET_GREY,
    Layer,
    Row,
    draw_views,
    subsample_points,
)
from regbench.harness.run.replay import check_rebuilt, open_run_dataset, rebuild_pair
from regbench.harness.spec.preprocess import Pipeline
from regbench.harness.stats.summaries import load_run
from regbench.suggest import did_you_mean
from regbench.types import Pair, PointCloud

log = logging.getLogger("regbench")

COLOR_BY = ("cloud", "error")
DEFAULT_MAX_POINTS = 20_000
#: More figures than this from one call is a sweep's worth: ask for a narrower selection instead.
MAX_FIGURES = 60
#: Under error colouring the colour bar runs from 0 to this percentile of the registered source's
#: distances, so a few far points (outliers, partial overlap) do not wash the scale out.
ERROR_PERCENTILE = 95.0


@dataclass(frozen=True)
class ShowCase:
    """One record and its rebuilt pair: what a panel set draws.

    Attributes:
        pair: the pair as the registrar received it (after the cell's perturbation and preprocessing).
        run_modality: the run dataset's modality (``sfm``, ``rgbd``…): the cue for modality panel sets.
        label, status: the record's registrar label and status (``ok``, ``failed``, ``skipped``…).
        cell, repeat, preprocess: the record's job coordinates.
        T_est: the estimated 4×4 transform (target ← source), None when the record has none.
        metrics: the record's metric values by key (``rre_deg``, ``rte_m``…).
        error: ``ErrorType: message`` of a record that did not succeed, else None.
    """

    pair: Pair
    run_modality: str
    label: str
    status: str
    cell: str
    repeat: int
    preprocess: str
    T_est: np.ndarray | None
    metrics: Mapping[str, float]
    error: str | None


@dataclass(frozen=True)
class ShowOptions:
    """How cases are drawn: ``color_by`` one of :data:`COLOR_BY`, at most ``max_points`` per cloud;
    ``ortho`` True / False draws the orthophoto figure always / never, None (auto) for SfM pairs only."""

    color_by: str = "cloud"
    max_points: int = DEFAULT_MAX_POINTS
    ortho: bool | None = None

    def check(self) -> None:
        if self.color_by not in COLOR_BY:
            raise ConfigError(f"--color-by {self.color_by!r}: unknown", hint=f"one of {', '.join(COLOR_BY)}")
        if self.max_points < 1:
            raise ConfigError(f"--max-points must be ≥ 1, got {self.max_points}")


#: A panel set draws one case into PNGs named ``<stem>…png`` under a folder and returns their paths, or
#: [] when it does not apply to the case.
PanelSet = Callable[[ShowCase, ShowOptions, Path, str], list[Path]]


def draw_pair_views(case: ShowCase, options: ShowOptions, out_dir: Path, stem: str) -> list[Path]:
    """The three-view figure of a case: the source at ``T_init``, at ``T_est`` and at ``T_gt`` over the
    target, one row each (a note where the record has no estimate or the pair no ground truth)."""
    pair = case.pair
    src = pair.source.points[subsample_points(pair.source.points, options.max_points)]
    tgt = pair.target.points[subsample_points(pair.target.points, options.max_points)]
    poses: list[tuple[str, np.ndarray | None, str]] = [
        ("initial (T_init)", pair.T_init, ""),
        ("registered (T_est)", case.T_est, f"{case.status}: no estimate\n{_wrap(case.error or '')}"),
        ("ground truth (T_gt)", pair.T_gt, "the pair has no ground truth"),
    ]
    by_error = options.color_by == "error"
    tree = nn_tree(pair.target.points) if by_error else None
    moved = {name: None if T is None else transform_points(T, src) for name, T, _ in poses}
    dist = {name: None if p is None or tree is None else tree.query(p)[0] for name, p in moved.items()}
    rows = []
    for name, _, note in poses:
        p = moved[name]
        if p is None:
            rows.append(Row(name, (), note))
            continue
        target = Layer(tgt, TARGET_GREY if by_error else TARGET_COLOR, "target")
        rows.append(Row(name, (target, Layer(p, SOURCE_COLOR, "source (moved)", values=dist[name]))))
    value_range = None
    if by_error:
        scale_from = next(d for d in (dist[name] for name, _, _ in poses[1:] + poses[:1]) if d is not None)
        vmax = float(np.percentile(scale_from, ERROR_PERCENTILE))
        value_range = (0.0, max(vmax, 1e-9))
    path = out_dir / f"{stem}.png"
    draw_views(
        rows,
        path,
        title=_case_title(case),
        value_range=value_range,
        value_label="source → nearest target point (m)",
    )
    return [path]


#: Run modalities whose pairs get the orthophoto figure unless ``--no-ortho``: aerial reconstructions of
#: a site with z up (the ``sfm`` and ``sfm-epochs`` datasets).
ORTHO_MODALITIES = ("sfm",)


def draw_pair_orthophotos(case: ShowCase, options: ShowOptions, out_dir: Path, stem: str) -> list[Path]:
    """The orthophoto figure ``<stem>_ortho.png`` of an SfM pair (or any pair under ``--ortho``): target,
    source at ``T_init`` and at ``T_est`` on one ground grid of the target, over the height differences
    h(source) − h(target) at ``T_gt``, ``T_init`` and ``T_est`` (:mod:`regbench.harness.report.orthoviews`);
    [] for other pairs."""
    wanted = case.run_modality in ORTHO_MODALITIES if options.ortho is None else options.ortho
    pair = case.pair
    if not wanted or not len(pair.source) or not len(pair.target):
        return []
    from regbench.harness.report.orthoviews import Panel, diff_limit, draw_orthophotos, pair_orthophotos

    keep_s = subsample_points(pair.source.points, options.max_points)
    keep_t = subsample_points(pair.target.points, options.max_points)
    colours = pair.source.colors is not None and pair.target.colors is not None
    poses = {"initial": pair.T_init, "registered": case.T_est, "truth": pair.T_gt}
    ortho = pair_orthophotos(
        pair.source.points[keep_s],
        pair.target.points[keep_t],
        poses,
        source_colors=pair.source.colors[keep_s] if colours else None,
        target_colors=pair.target.colors[keep_t] if colours else None,
    )
    missing = {
        "initial": "",
        "registered": f"{case.status}: no estimate\n{_wrap(case.error or '')}",
        "truth": "the pair has no ground truth",
    }

    def image(name: str, label: str) -> Panel:
        moved = ortho.source[name]
        if moved is None:
            return Panel(label, note=missing[name])
        score = ortho.similarity(name)
        if score is not None:
            label += f" · PSNR {score[0]:.1f} dB, SSIM {score[1]:.2f}"
        return Panel(label, ortho=moved)

    def diff(name: str, label: str) -> Panel:
        d = ortho.height_difference(name)
        return Panel(label, diff=d) if d is not None else Panel(label, note=missing[name])

    rows = [
        [Panel("target", ortho=ortho.target), image("initial", "source (T_init)"),
         image("registered", "source registered (T_est)")],
        [diff("truth", "Δh at ground truth (T_gt)"), diff("initial", "Δh unregistered (T_init)"),
         diff("registered", "Δh registered (T_est)")],
    ]  # fmt: skip
    limit = diff_limit([ortho.height_difference(n) for n in ("registered", "truth", "initial")])
    colour_note = "colour: height (the clouds have none)" if ortho.pseudo else "colour: the clouds' own"
    path = out_dir / f"{stem}_ortho.png"
    draw_orthophotos(
        rows,
        ["orthophotos", "h(source) − h(target)"],
        ortho.grid,
        path,
        title=f"{_case_title(case)} · orthophotos at {ortho.grid.gsd:.3g} m/px, {colour_note}",
        diff_range=limit,
    )
    return [path]


#: The panel sets each case is drawn with, in order; each returns [] for a case it does not apply to.
PANEL_SETS: dict[str, PanelSet] = {"views": draw_pair_views, "ortho": draw_pair_orthophotos}


def show_run(
    run_dir: Path | str,
    pair_id: str | None,
    *,
    registrar: str | None = None,
    out: Path | str | None = None,
    color_by: str = "cloud",
    max_points: int = DEFAULT_MAX_POINTS,
    ortho: bool | None = None,
) -> list[Path]:
    """Draw one pair of a finished run, one figure per record of it (each registrar label, and each cell,
    repeat and preprocessing the run has), into ``out`` (default ``RUN/show``); returns the PNG paths.
    SfM pairs (``ortho`` None), or every pair (``ortho`` True), also get an orthophoto figure per record.

    Raises:
        ConfigError: ``run_dir`` is not a run folder, or has no run.json; ``pair_id`` is None, or it or
            ``registrar`` has no record in it; the rebuilt pair is not the recorded one; bad options.
    """
    options = ShowOptions(color_by, max_points, ortho)
    options.check()
    run_dir = Path(run_dir)
    data = load_run(run_dir)
    records = data.records
    if records.empty:
        raise ConfigError(f"{run_dir} holds no records yet")
    if pair_id is None:
        raise ConfigError(
            f"name the pair of {run_dir} to draw with --pair ID", hint=_known_pairs("", records)
        )
    if pair_id not in set(records["pair_id"]):
        raise ConfigError(f"pair {pair_id!r} is not in run {run_dir}", hint=_known_pairs(pair_id, records))
    mine = records[records["pair_id"] == pair_id]
    if registrar is not None:
        labels = list(dict.fromkeys(mine["registrar_label"]))
        if registrar not in labels:
            raise ConfigError(
                f"registrar {registrar!r} has no record of pair {pair_id!r} in {run_dir}",
                hint=did_you_mean(registrar, labels),
            )
        mine = mine[mine["registrar_label"] == registrar]
    if len(mine) > MAX_FIGURES:
        raise ConfigError(
            f"pair {pair_id!r} has {len(mine)} records in {run_dir}, more than the {MAX_FIGURES} figures "
            "one call draws",
            hint="pick one registrar with --registrar LABEL",
        )
    if not data.info:
        raise ConfigError(f"{run_dir} has no run.json, so the pair cannot be rebuilt from its dataset")
    spec, dataset = open_run_dataset(data.info, str(run_dir))
    out_dir = Path(out) if out is not None else run_dir / "show"
    metrics = _metrics_by_job(data.metrics)
    stems = _stems(mine)
    rebuilt: dict[tuple[str, int, str], Pair] = {}
    paths: list[Path] = []
    for row in mine.to_dict("records"):
        key = (str(row["cell"]), int(row["repeat"]), str(row["preprocess"] or ""))
        where = f"{run_dir}: pair {pair_id}, registrar {row['registrar_label']}"
        if key not in rebuilt:
            try:
                rebuilt[key] = rebuild_pair(spec, dataset, pair_id, *key)
            except RegbenchError as exc:  # e.g. a file gone since the run, or a pair the run skipped
                raise ConfigError(
                    f"{where}: the pair cannot be rebuilt from the run's dataset "
                    f"(record {row['status']}): {exc.message}"
                ) from exc
        check_rebuilt(rebuilt[key], row, where)
        error = None
        if row["status"] != "ok":
            error = f"{row['error_type']}: {row['error_message']}"
            log.warning(
                "%s: the record is %s (%s); only the initial and ground-truth views are drawn",
                where,
                row["status"],
                error,
            )
        case = ShowCase(
            pair=rebuilt[key],
            run_modality=dataset.modality,
            label=str(row["registrar_label"]),
            status=str(row["status"]),
            cell=key[0],
            repeat=key[1],
            preprocess=key[2],
            T_est=row["T_est"],
            metrics=metrics.get(row["job_key"], {}),
            error=error,
        )
        for draw in PANEL_SETS.values():
            paths += draw(case, options, out_dir, stems[row["job_key"]])
    return paths


@dataclass(frozen=True)
class Preview:
    """What :func:`preview_cloud` wrote: the PNG, the cloud's point count and, after a pipeline, the
    count kept (None without one)."""

    path: Path
    n_points: int
    n_kept: int | None = None


def preview_cloud(
    cloud: PointCloud,
    *,
    name: str,
    out: Path | str,
    preprocess: str | None = None,
    max_points: int = DEFAULT_MAX_POINTS,
) -> Preview:
    """Draw one cloud in the three views to ``out/<name>.png``; with ``preprocess`` (a ``--preprocess``
    pipeline) a second row shows it after the pipeline, with the count kept. Every stage is applied to
    this one cloud, whatever its ``on=`` says."""
    ShowOptions(max_points=max_points).check()
    pipeline = Pipeline.parse(preprocess or "")
    rows = [_cloud_row(f"{'before: ' if pipeline else ''}{len(cloud)} points", cloud, max_points)]
    title, n_kept = name, None
    if pipeline:
        after = cloud
        for stage in pipeline.stages:
            after = stage.apply(after)
        n_kept = len(after)
        kept = f"{n_kept} of {len(cloud)} points kept ({100 * n_kept / len(cloud):.1f} %)"
        rows.append(_cloud_row(f"after: {kept}", after, max_points))
        title = f"{name}\npreprocess {pipeline.canonical()}: {kept}"
    path = Path(out) / f"{file_stem(name)}.png"
    draw_views(rows, path, title=title)
    return Preview(path, len(cloud), n_kept)


def _cloud_row(label: str, cloud: PointCloud, max_points: int) -> Row:
    if not len(cloud):
        return Row(label, (), "no points")
    keep = subsample_points(cloud.points, max_points)
    colors = None if cloud.colors is None else cloud.colors[keep]
    return Row(label, (Layer(cloud.points[keep], TARGET_COLOR, "points", colors=colors),))


def _case_title(case: ShowCase) -> str:
    """``pair · registrar (status) · RRE … · RTE …`` over the job coordinates."""
    head = f"{case.pair.pair_id} · {case.label} ({case.status})"
    for key, unit in (("rre_deg", "°"), ("rte_m", " m")):
        value = case.metrics.get(key)
        if value is not None and math.isfinite(value):
            head += f" · {key.split('_')[0].upper()} {value:.3g}{unit}"
    where = [f"cell {case.cell or 'none'}", f"repeat {case.repeat}"]
    if case.preprocess:
        where.append(f"preprocess {case.preprocess}")
    return f"{head}\n{', '.join(where)}"


def _metrics_by_job(metrics: Any) -> dict[str, dict[str, float]]:
    """job key → {metric: value} of the metrics without a parameter (τ-free ones: RRE, RTE…)."""
    out: dict[str, dict[str, float]] = {}
    if metrics.empty:
        return out
    plain = metrics[metrics["param"].isna()]
    for job, name, value in zip(plain["job_key"], plain["metric"], plain["value"], strict=True):
        out.setdefault(job, {})[name] = float(value)
    return out


def _stems(records: Any) -> dict[str, str]:
    """job key → file stem ``<pair>_<label>``, plus ``_c<k>`` / ``_r<n>`` / ``_p<k>`` for each of cell,
    repeat and preprocessing that differs between the records drawn (k: order of first appearance)."""
    varying = [c for c in ("cell", "repeat", "preprocess") if records[c].nunique() > 1]
    index = {c: {v: k for k, v in enumerate(dict.fromkeys(records[c]))} for c in varying}
    stems = {}
    for row in records.to_dict("records"):
        parts = [file_stem(str(row["pair_id"])), file_stem(str(row["registrar_label"]))]
        parts += [f"r{row['repeat']}" if c == "repeat" else f"{c[0]}{index[c][row[c]]}" for c in varying]
        stems[row["job_key"]] = "_".join(parts)
    return stems


def _known_pairs(pair_id: str, records: Any, shown: int = 5) -> str:
    """A hint naming a close pair id, if any, and the first few ids of the run."""
    ids = list(dict.fromkeys(records["pair_id"]))
    close = difflib.get_close_matches(pair_id, ids, n=1)
    few = ", ".join(ids[:shown]) + (f", … ({len(ids)} in all)" if len(ids) > shown else "")
    return (f"did you mean {close[0]!r}? " if close else "") + f"known pairs: {few}"


def file_stem(text: str) -> str:
    """``text`` usable as a file name (anything but letters, digits and ``._+@-`` becomes ``-``)."""
    return re.sub(r"[^A-Za-z0-9._+@-]+", "-", text).strip("-") or "x"


def _wrap(text: str, width: int = 48) -> str:
    """Break a long error message over lines that fit a panel."""
    import textwrap

    return "\n".join(textwrap.wrap(text, width)[:4])
