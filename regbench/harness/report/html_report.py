"""``regbench report RUN… --html DIR``: one static page of finished runs, readable without a server.

``DIR/index.html`` holds everything but the pictures: the CSS and JavaScript are inlined (from
``report_assets/``), and the per-pair records are an embedded JSON array the page draws rows from. The
pictures are PNG files copied or drawn next to it, under ``DIR/img/`` (with an SVG beside each plot), so
the folder opens from disk (``file://``) with no network. The page has, per run: provenance (command,
status, times, commit, dataset, success, machine, packages, the whole run.json), the summary table
(every column of the summary frame, sortable; ``X_lo`` / ``X_hi`` beside ``X`` are shown as its interval),
a sweep's breakdown table, success-vs-magnitude curves and breakdown bars (a plain run: success bars),
the records with a text filter, and the ``regbench show`` renders found in ``RUN/show/``. Several runs
get the combined summary (a ``run`` column, as ``regbench report`` prints it) on top and one section
each. Nothing in the run folders is changed.
"""

from __future__ import annotations

import html
import json
import math
import shlex
import shutil
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from regbench.harness.report.render import best_rows, format_value
from regbench.harness.report.rerender import report
from regbench.harness.run.runfolder import distinct_runs, run_labels
from regbench.harness.run.state import run_state
from regbench.harness.stats.summaries import is_summary_metric, load_run, success_column, wide_table
from regbench.success import SuccessCriterion, parse_success

#: The record columns the records table reads (besides the metrics).
RECORD_INPUTS = (
    "job_key",
    "registrar_label",
    "dataset",
    "pair_id",
    "cell",
    "preprocess",
    "repeat",
    "status",
    "error_type",
    "error_message",
    "n_source",
    "n_target",
    "time_register_s",
)
#: Records embedded per run at most (the page stays usable); the note says how many were left out.
MAX_EMBEDDED_RECORDS = 100_000
#: Rows the records table draws at once (filtering and sorting see them all).
ROWS_DRAWN = 1000
#: Summary columns whose interval is shown beside them: ``X_lo`` and ``X_hi``.
_INTERVAL = ("_lo", "_hi")


@dataclass
class Figure:
    """A picture on the page: its path relative to ``index.html``, a caption, an optional SVG twin."""

    src: str
    caption: str
    svg: str | None = None


@dataclass
class RunSection:
    """What the page shows of one run."""

    anchor: str
    run_dir: Path
    info: dict[str, Any]
    state: str | None
    summary: pd.DataFrame
    records: dict[str, Any]
    plots: list[Figure] = field(default_factory=list)
    breakdown: pd.DataFrame | None = None
    renders: list[Figure] = field(default_factory=list)
    #: The run's name on the page and in the combined table's ``run`` column (distinct per run).
    label: str = ""


def write_html_report(
    run_dirs: list[Path],
    out: Path | str,
    *,
    success: str | None = None,
    ci: float | None = None,
    ci_method: str | None = None,
) -> Path:
    """Write ``out/index.html`` (and ``out/img/``) for ``run_dirs`` scored under ``success`` (default:
    the runs' own criterion, as :func:`regbench.harness.report.rerender.report`), with the summaries'
    intervals at level ``ci`` by ``ci_method`` (default: the run's recorded ones); returns the page's path.

    Raises:
        ConfigError: a folder is not a run folder, the runs disagree on their criterion, bad ``success``.
    """
    out = Path(out)
    run_dirs = distinct_runs(run_dirs)  # a run given twice (or as results/latest too) is shown once
    _, summary = report(run_dirs, success=success, ci=ci, ci_method=ci_method)  # validates them too
    spec = success or str(_info(run_dirs[0]).get("success_spec") or "synthetic")
    criterion = parse_success(spec)
    img = out / "img"
    sections = []
    for k, (run_dir, label) in enumerate(zip(run_dirs, run_labels(run_dirs), strict=True)):
        own = summary
        if "run" in summary.columns:  # the combined table: this run's rows, without the run column
            own = summary[summary["run"] == label].drop(columns="run")
        section = _section(k, run_dir, own.reset_index(drop=True), criterion, spec, img, out)
        section.label = label
        sections.append(section)
    page = _page(summary if len(run_dirs) > 1 else None, sections, criterion.describe())
    out.mkdir(parents=True, exist_ok=True)
    path = out / "index.html"
    path.write_text(page, encoding="utf-8")
    return path


def _info(run_dir: Path) -> dict[str, Any]:
    from regbench.harness.run.runfolder import read_run_json

    return read_run_json(run_dir) if (Path(run_dir) / "run.json").is_file() else {}


def _section(
    k: int,
    run_dir: Path,
    summary: pd.DataFrame,
    criterion: SuccessCriterion,
    spec: str,
    img: Path,
    out: Path,
) -> RunSection:
    from regbench.harness.report import plots
    from regbench.harness.report.sweep_report import is_sweep_folder, rescore_sweep

    data = load_run(run_dir, RECORD_INPUTS)
    wide = wide_table(data.records, data.metrics)
    state = run_state(run_dir) if data.info else None
    section = RunSection(f"run{k}", run_dir, data.info, state, summary, {})
    here = img / section.anchor
    title = criterion.describe()
    if is_sweep_folder(run_dir):
        result = rescore_sweep(run_dir, success=spec)
        section.breakdown = result.breakdown
        if not result.curves.empty:
            section.plots += _figures(
                plots.plot_success_curves(result.curves, here, title=title),
                out,
                "success rate vs perturbation magnitude (dashed: negative sign)",
            )
            section.plots += _figures(
                plots.plot_breakdown_bars(result.breakdown, result.curves, here),
                out,
                "50% breakdown magnitude per curve (hatched: never failed; ?: unfinished)",
            )
        if "points" in (data.info.get("sweep") or {}).get("vary", []):
            section.plots += _figures(plots.plot_point_counts(wide, here), out, "time and error vs points")
    elif not summary.empty and "success" in summary.columns:
        section.plots += _figures(
            plots.plot_success_bars(summary, here, title=title), out, "success rate per summary row"
        )
    renders = _copy_renders(run_dir, here / "show", out)
    section.renders = [fig for fig, _ in renders]
    section.records = _records(wide, criterion, renders)
    return section


def _figures(paths: list[Path], out: Path, caption: str) -> list[Figure]:
    """The PNG of each saved plot (with its SVG twin), relative to the page."""
    pngs = [p for p in paths if p.suffix == ".png"]
    return [
        Figure(
            _rel(p, out),
            caption,
            _rel(p.with_suffix(".svg"), out) if p.with_suffix(".svg").exists() else None,
        )
        for p in pngs
    ]


def _rel(path: Path, out: Path) -> str:
    return path.relative_to(out).as_posix()


def _copy_renders(run_dir: Path, dest: Path, out: Path) -> list[tuple[Figure, str]]:
    """The ``regbench show`` PNGs of the run (``RUN/show/*.png``) copied under ``dest``, each with its
    file stem (``<pair>_<label>[_c<k>…]``, :func:`regbench.harness.report.show` names them)."""
    found = sorted((run_dir / "show").glob("*.png"))
    copied = []
    for png in found:
        dest.mkdir(parents=True, exist_ok=True)
        target = dest / png.name
        shutil.copyfile(png, target)
        copied.append((Figure(_rel(target, out), png.stem), png.stem))
    return copied


def _records(
    wide: pd.DataFrame, criterion: SuccessCriterion, renders: list[tuple[Figure, str]]
) -> dict[str, Any]:
    """The records table as ``{"columns": [...], "rows": [[...], ...], "total": N, "cap": ROWS_DRAWN}``.

    Columns: pair, registrar, cell / preprocess / repeat where they vary, status, success under the
    criterion (yes / no / null where it does not count), each summary metric the records hold, the point
    counts, the registration time (s), the error of a record that is not ok, and a link to its render.
    """
    if wide.empty:
        return {"columns": [], "rows": [], "total": 0, "cap": ROWS_DRAWN, "left_out": 0}
    frame = pd.DataFrame({"pair": wide["pair_id"], "registrar": wide["registrar_label"]})
    for optional in ("cell", "preprocess", "repeat"):
        if wide[optional].fillna("").astype(str).nunique() > 1:
            frame[optional] = wide[optional]
    frame["status"] = wide["status"]
    frame["success"] = success_column(wide, criterion)
    for col in wide.columns:
        if is_summary_metric(col.split("@", 1)[0]):
            frame[col] = wide[col]
    for col in ("n_source", "n_target", "time_register_s"):
        frame[col] = wide[col]
    error = wide["error_type"].fillna("").astype(str) + ": " + wide["error_message"].fillna("").astype(str)
    frame["error"] = error.where(wide["status"] != "ok", "")
    if renders:
        frame["render"] = _render_links(wide, renders)
    total = len(frame)
    frame = frame.iloc[:MAX_EMBEDDED_RECORDS]
    rows = [[_json_value(v) for v in row] for row in frame.itertuples(index=False)]
    return {
        "columns": list(frame.columns),
        "rows": rows,
        "total": total,
        "cap": ROWS_DRAWN,
        "left_out": total - len(frame),
    }


def _render_links(wide: pd.DataFrame, renders: list[tuple[Figure, str]]) -> list[str | None]:
    """Per record, the first render whose stem is ``<pair>_<label>`` (or starts with it and ``_``)."""
    from regbench.harness.report.show import file_stem

    by_prefix: dict[str, str] = {}
    for fig, stem in renders:
        by_prefix.setdefault(stem, fig.src)
    links = []
    for pair, label in zip(wide["pair_id"], wide["registrar_label"], strict=True):
        prefix = f"{file_stem(str(pair))}_{file_stem(str(label))}"
        link = by_prefix.get(prefix)
        if link is None:
            link = next((src for stem, src in by_prefix.items() if stem.startswith(prefix + "_")), None)
        links.append(link)
    return links


def _json_value(value: Any) -> Any:
    """A cell as JSON: NaN / None → null, numpy scalars → Python, floats to 6 significant digits."""
    if value is None or (isinstance(value, float | np.floating) and math.isnan(value)):
        return None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(f"{float(value):.6g}")
    if value is pd.NA:
        return None
    return str(value)


# ---------------------------------------------------------------------------------------------- the page


def _asset(name: str) -> str:
    return files("regbench.harness.report").joinpath("report_assets", name).read_text(encoding="utf-8")


def _page(combined: pd.DataFrame | None, sections: list[RunSection], success: str) -> str:
    e = html.escape
    names = ", ".join(s.label for s in sections)
    nav = " ".join(f'<a href="#{s.anchor}">{e(s.label)}</a>' for s in sections)
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>regbench report: {e(names)}</title>",
        f"<style>{_asset('report.css')}</style></head><body>",
        f"<h1>regbench report</h1><p class='note'>success: {e(success)}</p>",
        f"<nav>{nav}</nav>" if len(sections) > 1 else "",
    ]
    if combined is not None:
        parts += ["<h2 id='combined'>All runs</h2>", _table(combined, "summary-all")]
    for s in sections:
        parts.append(_section_html(s))
    parts.append(f"<script>{_asset('report.js')}</script></body></html>")
    return "\n".join(p for p in parts if p)


def _section_html(s: RunSection) -> str:
    e = html.escape
    real = s.run_dir.resolve().name  # results/latest: the folder it points to
    name = s.label or real  # with parent folders where two runs are named alike
    given = f" <span class='note'>({e(str(s.run_dir))})</span>" if real != s.run_dir.name else ""
    title = e(name) + given
    parts = [f"<section class='run' id='{s.anchor}'><h2>{title}</h2>"]
    if s.state:
        parts.append(f"<p class='warn'>{e(s.state)}</p>")
    parts += ["<h3>Provenance</h3>", _provenance(s.info, s.run_dir)]
    summary = (
        _table(s.summary, f"summary-{s.anchor}")
        if not s.summary.empty
        else "<p class='note'>no records yet</p>"
    )
    plots = ["<h3>Plots</h3>", "".join(_figure(f, "plot") for f in s.plots)] if s.plots else []
    if s.breakdown is not None:  # a sweep: its breakdown first; its summary has a row per magnitude
        parts += ["<h3>Breakdown</h3>", _table(s.breakdown, f"breakdown-{s.anchor}"), *plots]
        parts += ["<h3>Summary per magnitude</h3>", summary]
    else:
        parts += ["<h3>Summary</h3>", summary, *plots]
    parts += ["<h3>Records</h3>", _records_html(s)]
    if s.renders:
        parts += ["<h3>Renders (regbench show)</h3>", "".join(_figure(f, "render") for f in s.renders)]
    parts.append("</section>")
    return "\n".join(parts)


def _figure(fig: Figure, kind: str) -> str:
    e = html.escape
    svg = f" (<a href='{e(fig.svg)}'>SVG</a>)" if fig.svg else ""
    return (
        f"<figure class='{kind}'><a href='{e(fig.src)}'><img src='{e(fig.src)}' alt='{e(fig.caption)}'></a>"
        f"<figcaption>{e(fig.caption)}{svg}</figcaption></figure>"
    )


def _records_html(s: RunSection) -> str:
    rec = s.records
    if not rec["rows"]:
        return "<p class='note'>no records yet</p>"
    note = ""
    if rec["left_out"]:
        note = (
            f"<p class='note'>the first {len(rec['rows'])} of {rec['total']} records are embedded; "
            "records.csv in the run folder holds them all</p>"
        )
    payload = json.dumps(rec, separators=(",", ":"), allow_nan=False).replace("</", "<\\/")
    return (
        f"<section class='records' id='records-{s.anchor}'>{note}"
        "<div class='filter'><input type='search' placeholder='filter: words that every row shown contains "
        "(pair, registrar, status, cell…)' aria-label='filter records'> <span class='count'></span></div>"
        "<div class='scroll tall'><table class='records-table'></table></div>"
        f"<script type='application/json'>{payload}</script></section>"
    )


def _table(frame: pd.DataFrame, table_id: str) -> str:
    """A sortable table of every column of ``frame``; ``X_lo`` / ``X_hi`` beside ``X`` become its
    interval in X's cell (and are no columns of their own); best values (render's bold marks) in bold."""
    e = html.escape
    cols = list(frame.columns)
    intervals = {c for c in cols if all(f"{c}{s}" in cols for s in _INTERVAL)}
    hidden = {f"{c}{s}" for c in intervals for s in _INTERVAL}
    shown = [c for c in cols if c not in hidden]
    best = best_rows(frame[shown]) if len(frame) else {}
    head = "".join(f"<th scope='col'>{e(c)}</th>" for c in shown)
    body = []
    for i, row in enumerate(frame.to_dict("records")):
        cells = []
        for c in shown:
            value = row[c]
            text = e(format_value(value, c))
            if c in intervals:
                lo, hi = (format_value(row[f"{c}{s}"], c) for s in _INTERVAL)
                text += f"<span class='ci'>[{e(lo)}, {e(hi)}]</span>"
            numeric = isinstance(value, int | float | np.integer | np.floating) and not isinstance(
                value, bool
            )
            key = "" if value is None or (numeric and math.isnan(float(value))) else value
            classes = " ".join(
                x for x in ("num" if numeric else "", "best" if i in best.get(c, ()) else "") if x
            )
            cls = f" class='{classes}'" if classes else ""
            cells.append(f"<td{cls} data-v='{e(str(_sort_key(key)))}'>{text}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (
        f"<div class='scroll{' tall' if len(frame) > 15 else ''}'>"
        f"<table class='sortable' id='{e(table_id)}'><thead><tr>{head}</tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table></div>"
    )


def _sort_key(value: Any) -> Any:
    """What a cell sorts by: the full-precision number (repr), else the text."""
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, float | np.floating):
        return repr(float(value))
    return value


def _provenance(info: dict[str, Any], run_dir: Path) -> str:
    """Where, when, with what and how the run ran, from its run.json (all of it in a closed block)."""
    e = html.escape
    if not info:
        return "<p class='note'>no run.json: provenance unknown</p>"
    git = info.get("git") or {}
    dataset = info.get("dataset") or {}
    machine = info.get("machine") or {}
    packages = info.get("packages") or {}
    rows = [
        ("folder", str(run_dir)),
        ("status", str(info.get("status", "complete"))),
        ("command", shlex.join(str(a) for a in info.get("argv") or [])),
        ("started / ended", f"{info.get('started') or '–'} / {info.get('ended') or '–'}"),
        (
            "regbench",
            f"{info.get('regbench_version', '?')}, commit {git.get('commit', 'unknown')}"
            + (" (with local changes)" if git.get("dirty") else ""),
        ),
        (
            "dataset",
            ", ".join(f"{k}={v}" for k, v in dataset.items()) if isinstance(dataset, dict) else str(dataset),
        ),
        ("success (as run)", str(info.get("success", ""))),
        ("seed / repeats / jobs", f"{info.get('seed')} / {info.get('repeats')} / {info.get('n_jobs')}"),
        ("threads / device", f"{info.get('threads')} / {info.get('device')}"),
        ("machine", ", ".join(f"{k}: {v}" for k, v in machine.items())),
        ("packages", ", ".join(f"{k} {v}" for k, v in packages.items() if v)),
    ]
    if info.get("resumes"):
        rows.append(("resumed", f"{len(info['resumes'])} time(s)"))
    body = "".join(f"<tr><th scope='row'>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in rows)
    full = json.dumps(info, indent=2, default=str)
    return (
        f"<table class='prov'>{body}</table>"
        f"<details><summary>run.json</summary><pre>{e(full)}</pre></details>"
    )
