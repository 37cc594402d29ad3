"""Paired comparison and the gate on runs written through the real RecordStore."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

from regbench.errors import ConfigError, UnknownNameError
from regbench.harness.run.runfolder import write_run_json
from regbench.harness.run.store import RecordStore
from regbench.harness.stats.compare import compare_runs, holm, mcnemar, parse_stat
from regbench.harness.stats.gate import evaluate, parse_gate
from regbench.types import MetricValue, Record

PAIRS, REPEATS = 16, 2


def write_run(folder: Path, rre: dict[str, np.ndarray], skip: frozenset = frozenset()) -> Path:
    """A run folder whose registrar ``label`` has rotation error ``rre[label][pair, repeat]`` (degrees);
    ``rte_norm`` is 0.001 throughout, so success (synthetic: rre < 5°) follows rre alone."""
    folder.mkdir(parents=True)
    write_run_json(folder, {"success_spec": "synthetic", "status": "complete"})
    with RecordStore(folder / "records.sqlite") as store:
        for label, errors in rre.items():
            for p, r in np.ndindex(errors.shape):
                if (label, p, r) in skip:
                    continue
                store.add(
                    Record(
                        job_key=f"{label}|syn|pair-{p:03d}||r{r}",
                        registrar_label=label,
                        registrar_name=label,
                        registrar_params={},
                        dataset="syn",
                        dataset_version="1",
                        input_hash="sha256:0",
                        pair_id=f"pair-{p:03d}",
                        cell="",
                        repeat=r,
                        seed=r,
                        status="ok",
                        metrics=[
                            MetricValue("rre_deg", float(errors[p, r]), "deg"),
                            MetricValue("rte_norm", 0.001, ""),
                        ],
                    )
                )
    return folder


@pytest.fixture
def errors() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    good = rng.uniform(0.1, 2.0, size=(PAIRS, REPEATS))  # always below 5°: success everywhere
    bad = good + 3.5  # worse by construction on every record; fails where good > 1.5°
    bad[: PAIRS * 3 // 4] += 10.0  # and fails outright on three pairs in four
    return {"good": good, "bad": bad, "twin": good.copy()}


def row(table, registrar: str, statistic: str):
    (match,) = table[(table["registrar"] == registrar) & (table["statistic"] == statistic)].to_dict("records")
    return match


def test_a_worse_registrar_is_significant_and_an_identical_one_is_not(tmp_path: Path, errors) -> None:
    run = write_run(tmp_path / "run", errors)
    result = compare_runs([run], baseline="good", n_resamples=500)
    table = result.table
    assert set(table["statistic"]) == {"success", "rre_deg_median", "rte_norm_median"}  # the criterion's
    worse = row(table, "bad", "success")
    assert worse["n_pairs"] == PAIRS and worse["n_records"] == PAIRS * REPEATS
    assert worse["value_baseline"] == 1.0 and worse["diff"] == pytest.approx(worse["value"] - 1.0)
    assert worse["diff_hi"] < 0 and worse["significant"]
    rre = row(table, "bad", "rre_deg_median")
    assert rre["diff_lo"] > 3.0 and rre["significant"]  # every record 3.5°+ worse
    for stat in ("success", "rre_deg_median"):
        same = row(table, "twin", stat)
        assert (same["diff"], same["diff_lo"], same["diff_hi"], same["p"]) == (0.0, 0.0, 0.0, 1.0)
        assert not same["significant"]
    assert result.unpaired == []
    # Holm over the table's tests: each adjusted p at least its raw p, and in the raw order.
    assert (table["p_holm"] >= table["p"]).all()
    order = np.argsort(table["p"].to_numpy(), kind="stable")
    assert np.all(np.diff(table["p_holm"].to_numpy()[order]) >= 0)


def test_runs_pair_the_same_registrar_and_missing_records_are_named(tmp_path: Path, errors) -> None:
    old = write_run(tmp_path / "old", {"good": errors["good"]})
    dropped = frozenset({("good", 3, 1), ("good", 5, 0), ("good", 5, 1)})
    new = write_run(tmp_path / "new", {"good": errors["bad"]}, skip=dropped)
    result = compare_runs([old, new], stats=["success"], n_resamples=500)
    (only,) = result.unpaired
    assert only.only_side == [] and only.only_baseline == ["pair-003#1", "pair-005#0", "pair-005#1"]
    assert "3 only in old:good (pair-003#1, pair-005#0, pair-005#1)" in only.describe()
    got = row(result.table, "good", "success")
    assert got["run"] == "new" and got["baseline_run"] == "old"
    assert got["n_records"] == PAIRS * REPEATS - 3 and got["n_pairs"] == PAIRS - 1

    (fail,) = evaluate(result, parse_gate("success>-0.02"))
    assert not fail.passed and fail.line.startswith("FAIL success>-0.02 [good]: new − old = ")
    (relative,) = evaluate(result, parse_gate("success>-10%"))  # old success is 1: a relative change
    assert not relative.passed and "new/old − 1 = " in relative.line
    never = write_run(tmp_path / "never", {"good": errors["good"] + 10.0})  # old success 0
    (undecided,) = evaluate(compare_runs([never, new], stats=["success"]), parse_gate("success>-10%"))
    assert not undecided.passed and "the old value is 0" in undecided.line
    same = compare_runs([old, write_run(tmp_path / "copy", {"good": errors["good"]})], n_resamples=500)
    assert all(o.passed for o in evaluate(same, parse_gate("success>-0.02,rre_deg_median<+10%")))


def test_mcnemar_counts_pairs_and_is_the_exact_test_on_single_records() -> None:
    a = np.array([1, 1, 1, 1, 1, 1, 0, 1, 0, 0], float)
    b = np.array([0, 0, 0, 0, 0, 1, 1, 1, 0, 0], float)
    one_each = np.arange(10)
    assert mcnemar(a, b, one_each, 10) == pytest.approx(sps.binomtest(5, 6, 0.5).pvalue)
    # Two repeats per pair: a pair is one discordant unit, however many of its repeats differ.
    assert mcnemar(a, b, one_each // 2, 5) == pytest.approx(sps.binomtest(3, 4, 0.5).pvalue)
    assert mcnemar(a, a, one_each, 10) == 1.0


def test_holm_matches_the_step_down_definition() -> None:
    p = np.array([0.01, 0.04, 0.03, np.nan, 0.005])
    np.testing.assert_allclose(holm(p), [0.03, 0.06, 0.06, np.nan, 0.02])


def test_statistics_and_gate_rules_parse_or_name_what_is_wrong() -> None:
    assert parse_stat("rre_deg").name == "rre_deg_median"
    assert parse_stat("hit_rate@0.05_mean").column == "hit_rate@0.05"
    assert parse_stat("time_s_median").column == "time_register_s"
    with pytest.raises(UnknownNameError, match="rre_dg_median"):
        parse_stat("rre_dg_median")
    rules = parse_gate("success>-0.02, rre_deg_median<+10%")
    assert [(r.stat.name, r.op, r.margin, r.relative) for r in rules] == [
        ("success", ">", -0.02, False),
        ("rre_deg_median", "<", pytest.approx(0.1), True),
    ]
    for bad, says in (
        ("success>>1", "'success>>1' is not of the form"),
        ("rre_deg_median>-10%", "lower rre_deg_median is better"),
        ("succes>-0.02", "gate rule 'succes>-0.02': unknown statistic"),
        ("", "empty gate"),
    ):
        with pytest.raises(ConfigError, match=says.replace("(", r"\(")):
            parse_gate(bad)


def test_two_runs_named_alike_are_labelled_apart(tmp_path: Path, errors) -> None:
    """``a/RUN`` and ``b/RUN`` (same folder name) are two runs: labelled by their parent folders, and
    either may be the baseline; the same folder given twice (once through a link) is refused."""
    old = write_run(tmp_path / "a" / "run", {"good": errors["good"]})
    new = write_run(tmp_path / "b" / "run", {"good": errors["bad"]})
    result = compare_runs([old, new], stats=["success"], n_resamples=200)
    got = row(result.table, "good", "success")
    assert (got["run"], got["baseline_run"]) == ("b/run", "a/run")
    assert got["diff"] < 0 and got["significant"]
    flipped = compare_runs([old, new], baseline="b/run", stats=["success"], n_resamples=200)
    flipped = row(flipped.table, "good", "success")
    assert (flipped["run"], flipped["baseline_run"]) == ("a/run", "b/run") and flipped["diff"] > 0
    (tmp_path / "latest").symlink_to(old)
    with pytest.raises(ConfigError, match="a run is given twice"):
        compare_runs([old, tmp_path / "latest"], stats=["success"])
