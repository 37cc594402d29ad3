"""The HTML report (``regbench report RUN… --html DIR``): the page's structure, and the page in a real
headless Chromium (Debian's ``chromium`` driven by Playwright's Python API; skipped, with the reason,
where either is missing — ``.ci/run`` installs both)."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

from regbench.harness import api
from regbench.harness.campaigns.sweep_run import run_sweep
from regbench.harness.report import html_report
from regbench.harness.report.html_report import _table, write_html_report
from regbench.harness.report.show import show_run
from regbench.harness.run.executors import Execution
from regbench.harness.spec.runspec import RunSpec
from regbench.harness.stats.sweep import SweepSpec


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small default-suite-like run (identity and icp, 4 pairs, in-process) with one ``regbench show``
    render."""
    run_dir = api.run(
        methods=["identity", "icp"],
        pairs=4,
        points=400,
        out_root=tmp_path_factory.mktemp("html-plain"),
        execution=Execution(in_process=True),
        argv=["regbench", "run", "--pairs", "4"],
    ).run_dir
    show_run(run_dir, "0001-furniture", registrar="icp")
    return run_dir


@pytest.fixture(scope="module")
def sweep_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small sweep: icp on rx (both signs), 2 pairs, no bisection, in-process."""
    return run_sweep(
        RunSpec(methods=["icp"], pairs=2, points=300),
        SweepSpec(axes=["rx"], bisections=0),
        out_root=tmp_path_factory.mktemp("html-sweep"),
        execution=Execution(in_process=True),
    ).run_dir


class _Page(HTMLParser):
    """Collects what the structure test checks: tags' attributes, table headers, the JSON payloads."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.json: list[str] = []
        self._in_json = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))
        self._in_json = tag == "script" and dict(attrs).get("type") == "application/json"
        if self._in_json:
            self.json.append("")

    def handle_endtag(self, tag: str) -> None:
        self._in_json = False

    def handle_data(self, data: str) -> None:
        if self._in_json:
            self.json[-1] += data


def test_page_is_self_contained_and_holds_every_part(plain_run: Path, tmp_path: Path) -> None:
    page = write_html_report([plain_run], tmp_path / "page")
    text = page.read_text()
    assert not re.search(r"https?://", text), "the page must not reach the network"
    parsed = _Page()
    parsed.feed(text)
    # No external script, stylesheet or image: every src / href is relative and exists next to the page.
    refs = [a.get("src") or a.get("href") for t, a in parsed.tags if t in ("img", "a", "link", "script")]
    refs = [r for r in refs if r and not r.startswith("#")]
    assert refs, "expected the plots and the render as files"
    for ref in refs:
        assert not ref.startswith("/") and ":" not in ref, ref
        assert (page.parent / ref).is_file(), ref
    imgs = [a["src"] for t, a in parsed.tags if t == "img"]
    assert any("success_bars" in s for s in imgs) and any("/show/" in s for s in imgs), imgs
    # The summary table: every column of the run's summary frame, one row per summary row; the run's
    # --ci bounds X_lo / X_hi are no columns of their own but the interval in X's cells.
    _, summary = api.report([plain_run])
    assert f"<th scope='col'>{summary.columns[0]}</th>" in text
    bounded = [c for c in summary.columns if f"{c}_lo" in summary.columns and f"{c}_hi" in summary.columns]
    assert "success" in bounded
    for col in summary.columns:
        if col.endswith(("_lo", "_hi")) and col[:-3] in bounded:
            assert f">{col}</th>" not in text, col
        else:
            assert f">{col}</th>" in text, col
    assert text.count("<span class='ci'>[") >= len(bounded) * len(summary)
    # The records payload: one row per record, the render linked from the icp record of pair 0001.
    payload = json.loads(parsed.json[0])
    assert payload["total"] == len(payload["rows"]) == 8
    cols = payload["columns"]
    for col in ("pair", "registrar", "status", "success", "rre_deg", "rte_m", "time_register_s", "render"):
        assert col in cols, col
    linked = [r for r in payload["rows"] if r[cols.index("render")]]
    assert [(r[cols.index("pair")], r[cols.index("registrar")]) for r in linked] == [
        ("0001-furniture", "icp")
    ]
    # Provenance from run.json.
    assert "regbench run --pairs 4" in text and "Provenance" in text


def test_records_beyond_the_cap_are_left_out_with_a_note(
    plain_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(html_report, "MAX_EMBEDDED_RECORDS", 3)
    text = write_html_report([plain_run], tmp_path / "page").read_text()
    parsed = _Page()
    parsed.feed(text)
    payload = json.loads(parsed.json[0])
    assert len(payload["rows"]) == 3 and payload["total"] == 8 and payload["left_out"] == 5
    assert "the first 3 of 8 records are embedded" in text


def test_sweep_page_has_breakdown_table_curves_and_bars(sweep_run: Path, tmp_path: Path) -> None:
    page = write_html_report([sweep_run], tmp_path / "page")
    text = page.read_text()
    assert "<h3>Breakdown</h3>" in text and ">rx+</td>" in text and ">rx-</td>" in text
    assert "success_vs_magnitude.png" in text and "breakdown_bars.png" in text
    for name in ("success_vs_magnitude.png", "breakdown_bars.png"):
        assert (page.parent / "img" / "run0" / name).stat().st_size > 1000
    assert not (sweep_run / "index.html").exists()  # the run folder is not written to


def test_two_runs_get_a_combined_table_and_a_section_each(plain_run: Path, tmp_path: Path) -> None:
    """Two distinct runs named alike (copies in a/ and b/) keep their own rows, labelled a/NAME and
    b/NAME; the same run given twice (as a ``latest`` link and as its folder) is one section."""
    a, b = (tmp_path / side / plain_run.name for side in ("a", "b"))
    shutil.copytree(plain_run, a)
    shutil.copytree(plain_run, b)
    latest = tmp_path / "b" / "latest"
    latest.symlink_to(plain_run.name, target_is_directory=True)
    text = write_html_report([a, b, latest], tmp_path / "page").read_text()
    assert "id='summary-all'" in text and "id='run0'" in text and "id='run1'" in text
    assert "id='run2'" not in text  # b/latest is b's run, shown once
    summary = api.report([plain_run])[1]
    combined = api.report([a, b, latest])[1]
    assert sorted(set(combined["run"])) == [f"a/{plain_run.name}", f"b/{plain_run.name}"]
    for label in (f"a/{plain_run.name}", f"b/{plain_run.name}"):
        mine = combined[combined["run"] == label].drop(columns="run").reset_index(drop=True)
        assert mine["n"].tolist() == summary["n"].tolist()  # its own rows, not the two runs' mixed
        assert f">{label}</a>" in text  # the nav names each run by its distinct label


def test_interval_columns_become_the_cell_of_their_statistic() -> None:
    frame = pd.DataFrame(
        {
            "registrar": ["a", "b"],
            "success": [0.5, 1.0],
            "success_lo": [0.25, 0.75],
            "success_hi": [0.75, 1.0],
            "rre_deg_median": [2.0, math.nan],
        }
    )
    text = _table(frame, "t")
    assert ">success_lo</th>" not in text and ">success_hi</th>" not in text
    assert "50.0%<span class='ci'>[25.0%, 75.0%]</span>" in text
    assert "data-v='0.5'" in text  # sorted by the statistic itself
    assert "class='num' data-v=''>–</td>" in text  # a missing value sorts last, shown as a dash
    assert "class='num best' data-v='1.0'>100.0%" in text  # the best success in bold


def test_report_cli_html_writes_the_page_and_refuses_a_file(plain_run: Path, tmp_path: Path) -> None:
    from regbench.cli.main import main

    assert main(["report", str(plain_run), "--html", str(tmp_path / "page")]) == 0
    assert (tmp_path / "page" / "index.html").is_file()
    (tmp_path / "taken").write_text("x")
    assert main(["report", str(plain_run), "--html", str(tmp_path / "taken")]) == 1


# --------------------------------------------------------------------------------- in a real browser

#: Launch flags that keep a headless Chromium quiet on a machine without network.
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def chromium_executable() -> str:
    """The system Chromium ($REGBENCH_CHROMIUM, else ``chromium`` on PATH), or skip with the reason."""
    found = (
        os.environ.get("REGBENCH_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    )
    if not found:
        pytest.skip("no chromium executable (apt-get install -y chromium; .ci/run installs it)")
    return found


@pytest.mark.slow
def test_page_in_headless_chromium(plain_run: Path, sweep_run: Path, tmp_path: Path) -> None:
    executable = chromium_executable()
    sync_api = pytest.importorskip(
        "playwright.sync_api", reason="playwright is not installed (the test extra)"
    )
    plain = write_html_report([plain_run], tmp_path / "plain")
    sweep = write_html_report([sweep_run], tmp_path / "sweep")
    _, summary = api.report([plain_run])
    with sync_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"), executable_path=executable, headless=True, args=CHROMIUM_FLAGS
        )
        try:
            page = context.new_page()
            problems: list[str] = []
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda exc: problems.append(str(exc)))
            page.on("requestfailed", lambda r: problems.append(f"failed: {r.url}"))
            for path in (sweep, plain):  # the plain page last: the checks below run on it
                page.goto(path.as_uri())
                page.wait_for_load_state("load")
                sizes = page.eval_on_selector_all(
                    "img", "imgs => imgs.map(i => [i.complete, i.naturalWidth])"
                )
                assert len(sizes) >= 2 and all(done and width > 0 for done, width in sizes), (path, sizes)
            assert problems == []

            # Sorting: clicking a header reorders the rows by that column's values.
            table = "#summary-run0"
            col = list(summary.columns).index("rre_deg_median")
            reg = list(summary.columns).index("registrar")

            def column(i: int) -> list[str]:
                return page.eval_on_selector_all(
                    f"{table} tbody tr", f"rows => rows.map(r => r.cells[{i}].textContent)"
                )

            assert column(reg) == list(summary["registrar"])  # as summarized: identity first
            header = page.locator(f"{table} th").nth(col)
            header.click()
            ascending = list(summary.sort_values("rre_deg_median")["registrar"])
            assert column(reg) == ascending and ascending != list(summary["registrar"])
            keys = [
                float(v)
                for v in page.eval_on_selector_all(
                    f"{table} tbody tr", f"rows => rows.map(r => r.cells[{col}].dataset.v)"
                )
            ]
            assert keys == sorted(keys)
            header.click()
            assert column(reg) == ascending[::-1]

            # The filter: fewer rows, every one of them matching.
            rows = "#records-run0 tbody tr"
            assert page.locator(rows).count() == 8
            page.fill("#records-run0 input", "0002 icp")
            shown = page.eval_on_selector_all(rows, "rows => rows.map(r => r.textContent.toLowerCase())")
            assert len(shown) == 1 and "0002-" in shown[0] and "icp" in shown[0]
            page.fill("#records-run0 input", "identity")
            shown = page.eval_on_selector_all(rows, "rows => rows.map(r => r.cells[1].textContent)")
            assert shown == ["identity"] * 4
            assert "4 of 8 records" in page.inner_text("#records-run0 .count")
            assert problems == []
        finally:
            context.close()


def test_run_labels_are_distinct_and_a_run_given_twice_is_one(tmp_path: Path) -> None:
    from regbench.harness.run.runfolder import distinct_runs, run_labels

    for d in ("x/a/r1", "x/b/r1", "x/b/r2"):
        (tmp_path / d).mkdir(parents=True)
    (tmp_path / "x" / "b" / "latest").symlink_to("r2", target_is_directory=True)
    given = [tmp_path / "x/a/r1", tmp_path / "x/b/r1", tmp_path / "x/b/latest", tmp_path / "x/b/r2"]
    runs = distinct_runs(given)
    assert runs == given[:3]  # b/r2 is b/latest's target: kept once, as first given
    assert run_labels(runs) == ["a/r1", "b/r1", "b/r2"]  # latest by the run it links to
    assert run_labels([tmp_path / "x/a/r1", tmp_path / "x/b/r2"]) == ["r1", "r2"]
