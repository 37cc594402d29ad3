"""Summaries, success at report time, and the CSV / Markdown / LaTeX renderings."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regbench.errors import ConfigError
from regbench.harness import api
from regbench.harness.report.render import tex_escape, to_csv, to_latex, to_markdown
from regbench.harness.stats.summaries import column_direction, summarize
from regbench.success import parse_success


def wide(rows: list[dict]) -> pd.DataFrame:
    base = {"dataset": "d", "cell": "", "time_register_s": 0.1}
    return pd.DataFrame([{**base, **r} for r in rows])


def test_success_counts_failed_as_miss_and_leaves_out_skipped_and_unevaluable() -> None:
    df = wide(
        [
            {"registrar_label": "a", "status": "ok", "rre_deg": 1.0, "rte_norm": 0.001},  # success
            {"registrar_label": "a", "status": "ok", "rre_deg": 9.0, "rte_norm": 0.001},  # miss
            {"registrar_label": "a", "status": "failed", "rre_deg": np.nan, "rte_norm": np.nan},  # miss
            {"registrar_label": "a", "status": "skipped", "rre_deg": np.nan, "rte_norm": np.nan},  # out
            {"registrar_label": "a", "status": "ok", "rre_deg": np.nan, "rte_norm": np.nan},  # no GT: out
        ]
    )
    s = summarize(df, parse_success("synthetic")).iloc[0]
    assert s["n"] == 5 and s["n_ok"] == 3
    assert s["success"] == pytest.approx(1 / 3)
    # Error statistics are over ok records with values only.
    assert s["rre_deg_mean"] == pytest.approx(5.0)
    assert s["rre_deg_median"] == pytest.approx(5.0)
    assert s["rre_deg_p90"] == pytest.approx(1.0 + 0.9 * 8.0)
    assert s["time_s_median"] == pytest.approx(0.1)


def test_cell_column_only_when_cells_differ() -> None:
    ok = {"registrar_label": "a", "status": "ok", "rre_deg": 1.0, "rte_norm": 0.0}
    rows = [{**ok, "cell": c} for c in "xy"]
    assert "cell" in summarize(wide(rows), parse_success("synthetic")).columns
    rows = [{"registrar_label": "a", "status": "ok", "rre_deg": 1.0, "rte_norm": 0.0}]
    assert "cell" not in summarize(wide(rows), parse_success("synthetic")).columns


def summary_two_rows() -> pd.DataFrame:
    df = wide(
        [
            {"registrar_label": "good_one", "status": "ok", "rre_deg": 1.0, "rte_norm": 0.001},
            {"registrar_label": "bad", "status": "ok", "rre_deg": 20.0, "rte_norm": 0.5},
        ]
    )
    return summarize(df, parse_success("synthetic"))


def test_markdown_bolds_best_per_column_and_names_the_criterion() -> None:
    md = to_markdown(summary_two_rows())
    good = next(line for line in md.splitlines() if line.startswith("| good"))
    bad = next(line for line in md.splitlines() if line.startswith("| bad"))
    assert "**100.0%**" in good and "**1**" in good
    assert "**" not in bad.replace("| bad", "")  # nothing of the worse row is bold
    assert "Success: synthetic (rre_deg<5, rte_norm<0.02)." in md


def test_latex_is_booktabs_with_bold_best_and_escaped_names() -> None:
    tex = to_latex(summary_two_rows())
    assert "\\toprule" in tex and "\\midrule" in tex and "\\bottomrule" in tex
    assert "good\\_one" in tex and "rre\\_deg\\_mean" in tex
    assert "\\textbf{100.0\\%}" in tex
    assert tex_escape("a_b&c%") == "a\\_b\\&c\\%"


def test_csv_keeps_full_precision() -> None:
    s = summary_two_rows()
    back = pd.read_csv(__import__("io").StringIO(to_csv(s)))
    np.testing.assert_allclose(back["rte_norm_mean"], s["rte_norm_mean"], rtol=1e-9)


def test_column_directions() -> None:
    assert column_direction("success") == "higher"
    assert column_direction("rre_deg_p90") == "lower"
    assert column_direction("hit_rate@0.05_median") == "higher"
    assert column_direction("time_s_median") == "lower"
    assert column_direction("n_ok") is None


def test_report_puts_runs_side_by_side(tmp_path: Path) -> None:
    a = api.run(methods=["identity"], pairs=2, points=600, out_root=tmp_path, label="a")
    b = api.run(methods=["identity", "icp"], pairs=2, points=600, out_root=tmp_path, label="b")
    text, summary = api.report([a.run_dir, b.run_dir], fmt="md")
    assert list(summary["run"]) == [a.run_dir.name, b.run_dir.name, b.run_dir.name]
    assert list(summary["registrar"]) == ["identity", "identity", "icp"]
    assert a.run_dir.name in text and b.run_dir.name in text
    c = api.run(methods=["icp"], pairs=2, points=600, out_root=tmp_path, label="c", success="3dmatch")
    with pytest.raises(ConfigError, match="different success criteria"):
        api.report([a.run_dir, c.run_dir])
    _, rescored = api.report([a.run_dir, c.run_dir], success="kitti")
    assert not math.isnan(rescored["success"].iloc[0])


def test_urr_accuracy_columns_equal_a_hand_computation() -> None:
    """Five records: ok ones score each threshold, the failed one is a miss, the skipped one is left out;
    the chamfer columns count only the records that have chamfer_urr (the no-frames one is left out)."""
    recs = [  # rre_deg, rte_m, chamfer_urr_x1e3
        ("ok", 2.0, 0.03, 0.5),
        ("ok", 7.0, 0.08, 3.0),
        ("ok", 30.0, 0.20, np.nan),  # a pair without RGB-D frames
        ("failed", np.nan, np.nan, np.nan),
        ("skipped", np.nan, np.nan, np.nan),
    ]
    df = wide(
        [
            {"registrar_label": "a", "status": st, "rre_deg": r, "rte_m": t, "chamfer_urr_x1e3": c}
            for st, r, t, c in recs
        ]
    )
    s = summarize(df, parse_success("urr"))
    row = s.iloc[0]
    # Counted: 3 ok + 1 failed = 4 for pose; chamfer: 2 ok with a value + 1 failed = 3.
    hand = {
        "acc_rot5": 1 / 4,
        "acc_rot10": 2 / 4,
        "acc_rot45": 3 / 4,
        "acc_trans5": 1 / 4,
        "acc_trans10": 2 / 4,
        "acc_trans25": 3 / 4,
        "acc_chamfer1": 1 / 3,
        "acc_chamfer5": 2 / 3,
        "acc_chamfer10": 2 / 3,
        "rre_deg_mean": 13.0,
        "rre_deg_median": 7.0,
        "rte_m_mean": 0.31 / 3,
        "rte_m_median": 0.08,
        "chamfer_urr_x1e3_mean": 1.75,
        "chamfer_urr_x1e3_median": 1.75,
        "success": 1 / 4,  # rre < 5 and rte < 5 cm
    }
    for column, value in hand.items():
        assert row[column] == pytest.approx(value), column
    cols = list(s.columns)
    block = [c.name for c in parse_success("urr").columns]
    assert cols[cols.index("n_target_median") + 1 : cols.index("n_target_median") + 1 + len(block)] == block
    assert cols.count("rre_deg_mean") == 1 and "rre_deg_p90" in cols  # the generic stats still follow
    assert column_direction("acc_rot5") == "higher"
    md = to_markdown(s)
    assert "acc_chamfer10" in md and "25.0%" in md  # accuracies print as percentages
    assert "acc_rot5" in to_latex(s).replace("\\_", "_") and "acc_trans25" in to_csv(s)


def test_accuracy_columns_only_with_a_criterion_that_asks() -> None:
    df = wide([{"registrar_label": "a", "status": "ok", "rre_deg": 1.0, "rte_norm": 0.0}])
    assert not any(c.startswith("acc_") for c in summarize(df, parse_success("synthetic")).columns)
