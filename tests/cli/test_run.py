"""``regbench run`` and ``regbench report`` end to end, as a new user runs them."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from regbench.harness.spec.runspec import usable_cores
from regbench.harness.stats.summaries import load_run, wide_table

from .conftest import RunCli, run_dirs

RUN_FILES = (
    "run.json",
    "records.sqlite",
    "records.csv",
    "summary.csv",
    "summary.md",
    "summary.tex",
    "run.log",
)


def summary_rows(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "summary.csv").set_index("registrar")


@pytest.mark.slow
def test_default_suite_meets_its_promise(cli: RunCli, tmp_path: Path) -> None:
    """`regbench run` with no arguments: 24 synthetic pairs, 5k points, identity / icp / icp-plane."""
    res = cli("run")
    assert res.returncode == 0, res.stderr
    (run_dir,) = run_dirs(tmp_path / "results")
    summary = summary_rows(run_dir)
    assert set(summary.index) == {"identity", "icp", "icp-plane"}
    assert (summary["n"] == 24).all()
    assert summary.loc["icp", "success"] >= 0.9
    assert summary.loc["icp", "success"] > summary.loc["identity", "success"]
    info = json.loads((run_dir / "run.json").read_text())
    assert info["dataset"]["options"]["points"] == 5000
    assert info["cells"] == ["noise=0.002,rotate=0..20,translate=0..0.05"]
    assert info["success"].startswith("synthetic")
    assert "icp" in res.stdout and "success" in res.stdout  # the rich table on stdout


def test_run_folder_holds_every_file_and_report_rerenders(cli: RunCli, tmp_path: Path) -> None:
    res = cli("run", "--pairs", "4", "--points", "1500", "--methods", "identity,icp")
    assert res.returncode == 0, res.stderr
    (run_dir,) = run_dirs(tmp_path / "results")
    assert re.fullmatch(r"\d{8}T\d{6}Z_synthetic", run_dir.name)
    for name in RUN_FILES:
        assert (run_dir / name).is_file(), name
    latest = tmp_path / "results" / "latest"
    assert latest.is_symlink() and latest.resolve() == run_dir.resolve()
    info = json.loads((run_dir / "run.json").read_text())
    for key in (
        "argv",
        "spec",
        "registrars",
        "dataset",
        "seed",
        "packages",
        "git",
        "machine",
        "threads",
        "device",
        "started",
        "ended",
        "schema_version",
    ):
        assert key in info, key
    assert info["status"] == "complete" and info["n_records"] == 8
    assert info["dataset"]["input_hash"].startswith("sha256:")
    assert info["registrars"]["icp"]["params"]["max_iteration"] == 30
    assert info["packages"]["open3d"] and info["machine"]["cores"]

    for fmt in ("md", "csv", "tex"):
        again = cli("report", str(run_dir), "--format", fmt)
        assert again.returncode == 0, again.stderr
        assert again.stdout == (run_dir / f"summary.{fmt}").read_text(), fmt

    # Intervals: on by default (seeded with the run's seed, recorded), off with --ci 0.
    assert info["ci"] == {"level": 0.95, "method": "bca", "resamples": 1000, "seed": info["seed"]}
    own = summary_rows(run_dir)
    assert {"success_lo", "success_hi", "rre_deg_median_lo", "rre_deg_median_hi"} <= set(own.columns)
    assert (own["success_lo"] <= own["success"]).all() and (own["success"] <= own["success_hi"]).all()
    bare = cli("report", str(run_dir), "--format", "csv", "--ci", "0")
    assert bare.returncode == 0, bare.stderr
    bare_table = pd.read_csv(__import__("io").StringIO(bare.stdout))
    assert not [c for c in bare_table.columns if c.endswith(("_lo", "_hi"))]
    assert list(bare_table.columns) == [
        c for c in own.reset_index().columns if not c.endswith(("_lo", "_hi"))
    ]
    narrow = cli("report", str(run_dir), "--format", "csv", "--ci", "0.5", "--ci-method", "percentile")
    assert narrow.returncode == 0, narrow.stderr
    half = pd.read_csv(__import__("io").StringIO(narrow.stdout)).set_index("registrar")
    assert (
        half["rre_deg_median_hi"] - half["rre_deg_median_lo"]
        < own["rre_deg_median_hi"] - own["rre_deg_median_lo"]
    ).all()
    console = cli("report", str(run_dir))
    assert "[lo, hi] under each value: 95% BCa bootstrap over pairs" in console.stdout
    bad = cli("report", str(run_dir), "--ci", "95")
    assert bad.returncode == 1 and "error: --ci 95 is not a confidence level" in bad.stderr

    rescored = cli("report", str(run_dir), "--success", "3dmatch", "--format", "csv")
    assert rescored.returncode == 0, rescored.stderr
    table = pd.read_csv(__import__("io").StringIO(rescored.stdout)).set_index("registrar")
    # Re-derived from stored errors under the looser 3dmatch rule (15°, 0.3 m): identity at ≤20° passes more.
    assert table.loc["identity", "success"] >= summary_rows(run_dir).loc["identity", "success"]
    data = load_run(run_dir)
    wide = wide_table(data.records, data.metrics)
    expected = ((wide["rre_deg"] < 15) & (wide["rte_m"] < 0.3)).groupby(wide["registrar_label"]).mean()
    assert table.loc["identity", "success"] == expected["identity"]


def test_same_seed_same_records(cli: RunCli, tmp_path: Path) -> None:
    args = (
        "run",
        "--pairs",
        "3",
        "--points",
        "2000",
        "--methods",
        "icp,icp-plane",
        "--repeats",
        "2",
        "--threads",
        str(min(2, usable_cores())),  # two threads where there are two cores (--threads may not exceed them)
    )
    assert cli(*args).returncode == 0
    assert cli(*args).returncode == 0
    a, b = (load_run(d) for d in run_dirs(tmp_path / "results"))
    assert list(a.records["job_key"]) == list(b.records["job_key"])
    for Ta, Tb in zip(a.records["T_est"], b.records["T_est"], strict=True):
        np.testing.assert_allclose(Ta, Tb, rtol=1e-6, atol=1e-9)
    ma = a.metrics.sort_values(["job_key", "metric", "param"]).reset_index(drop=True)
    mb = b.metrics.sort_values(["job_key", "metric", "param"]).reset_index(drop=True)
    assert ma[["job_key", "metric"]].equals(mb[["job_key", "metric"]])
    np.testing.assert_allclose(ma["value"], mb["value"], rtol=1e-6, atol=1e-9)
    # Different repeats draw different perturbations.
    perturb = a.records.set_index("job_key")["perturbation"]
    r0 = perturb[[k for k in perturb.index if k.endswith("r0")]].map(lambda p: p["perturb:rotate_deg"])
    r1 = perturb[[k for k in perturb.index if k.endswith("r1")]].map(lambda p: p["perturb:rotate_deg"])
    assert not np.allclose(r0.to_numpy(), r1.to_numpy())


def test_unknown_method_suggests_the_right_one(cli: RunCli, tmp_path: Path) -> None:
    res = cli("run", "--methods", "icpp")
    assert res.returncode == 1
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, res.stderr
    assert "icpp" in lines[0] and "did you mean 'icp'" in lines[0]
    assert not (tmp_path / "results").exists()


def test_bad_param_fails_before_any_job(cli: RunCli, tmp_path: Path) -> None:
    for bad in ("icp.max_iteration=0", "icp.max_iteraton=5", "icpx.max_iteration=5", "icp.max_iteration"):
        res = cli("run", "--methods", "icp", "--param", bad)
        assert res.returncode == 1, (bad, res.stderr)
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr
        assert not (tmp_path / "results").exists(), bad
    res = cli("run", "--methods", "icp", "--param", "icp.max_iteraton=5")
    assert "did you mean 'max_iteration'" in res.stderr


def test_param_and_config_variants_are_recorded(cli: RunCli, tmp_path: Path) -> None:
    (tmp_path / "cfg.toml").write_text(
        'methods = ["icp", "tight-icp", "icp+icp-plane"]\n'
        "[registrars.tight-icp]\n"
        'use = "icp"\n'
        "max_correspondence_distance = 0.05\n"
        "[dataset]\n"
        "pairs = 2\n"
        "points = 1000\n"
        "[run]\n"
        'success = "rre_deg<5,rte_m<0.05"\n'
    )
    res = cli(
        "run",
        "--config",
        "cfg.toml",
        "--param",
        "icp.max_iteration=50",
        "--param",
        "icp+icp-plane.icp-plane.max_iteration=7",
    )
    assert res.returncode == 0, res.stderr
    (run_dir,) = run_dirs(tmp_path / "results")
    info = json.loads((run_dir / "run.json").read_text())
    regs = info["registrars"]
    assert regs["icp"]["params"]["max_iteration"] == 50
    assert regs["tight-icp"]["params"]["max_correspondence_distance"] == 0.05
    assert regs["tight-icp"]["params"]["max_iteration"] == 30
    assert regs["icp+icp-plane"]["params"]["1:icp-plane"]["max_iteration"] == 7
    assert info["success_spec"] == "rre_deg<5,rte_m<0.05"
    assert set(summary_rows(run_dir).index) == {"icp", "tight-icp", "icp+icp-plane"}


def test_quiet_prints_no_chatter(cli: RunCli) -> None:
    res = cli("run", "--pairs", "2", "--points", "800", "--methods", "icp", "--quiet")
    assert res.returncode == 0
    assert res.stderr.strip() == ""
    assert "icp" in res.stdout


def test_report_refuses_a_criterion_on_unrecorded_metrics(cli: RunCli, tmp_path: Path) -> None:
    assert cli("run", "--pairs", "2", "--points", "800", "--methods", "icp").returncode == 0
    (run_dir,) = run_dirs(tmp_path / "results")
    # 800 points: the synthetic default τ is 0.02·√(5000/800) = 0.05 m, so only hit_rate@0.05 exists.
    res = cli("report", str(run_dir), "--success", "hit_rate@0.3>0.6")
    assert res.returncode == 1
    assert (
        "hit_rate@0.3" in res.stderr and "recorded metrics:" in res.stderr and "hit_rate@0.05" in res.stderr
    )
    assert cli("report", str(run_dir), "--success", "hit_rate@0.05>0.6").returncode == 0


def test_records_csv_holds_json_and_exact_transforms(cli: RunCli, tmp_path: Path) -> None:
    assert cli("run", "--pairs", "2", "--points", "800", "--methods", "icp").returncode == 0
    (run_dir,) = run_dirs(tmp_path / "results")
    csv = pd.read_csv(run_dir / "records.csv")
    params = json.loads(csv.loc[0, "registrar_params"])
    assert params["max_iteration"] == 30 and params["max_correspondence_distance"] is None
    assert json.loads(csv.loc[0, "perturbation"])["perturb:spec"]
    T = np.array([float(v) for v in csv.loc[0, "T_est"].split(",")]).reshape(4, 4)
    assert np.array_equal(T, load_run(run_dir).records.loc[0, "T_est"])


def test_resume_refuses_changed_registrar_params(cli: RunCli, tmp_path: Path) -> None:
    assert cli("run", "--pairs", "2", "--points", "800", "--methods", "icp").returncode == 0
    (run_dir,) = run_dirs(tmp_path / "results")
    info = json.loads((run_dir / "run.json").read_text())
    info["registrars"]["icp"]["params"]["max_iteration"] = 99  # as if the code's defaults had changed
    (run_dir / "run.json").write_text(json.dumps(info))
    res = cli("run", "--resume", str(run_dir))
    assert res.returncode == 1 and "parameters changed" in res.stderr


def test_report_rescores_a_sweep_folder(cli: RunCli, tmp_path: Path) -> None:
    res = cli("sweep", "--methods", "icp", "--vary", "rotation", "--pairs", "2", "--points", "600", "--quiet")
    assert res.returncode == 0, res.stderr
    (sweep_dir,) = run_dirs(tmp_path / "results")
    own = pd.read_csv(sweep_dir / "breakdown.csv")
    assert list(own.columns[3:6]) == ["breakdown", "breakdown_lo", "breakdown_hi"]
    res = cli("report", str(sweep_dir))
    assert res.returncode == 0, res.stderr
    assert "breakdown" in res.stdout and "first_failure_median" in res.stdout
    assert "breakdown_ci" in res.stdout  # the interval as one [lo, hi] column
    assert f"{own.loc[0, 'breakdown']:.4g}" in res.stdout
    res = cli("report", str(sweep_dir), "--success", "rre_deg<0", "--out", "strict")
    assert res.returncode == 0, res.stderr
    assert "1 curve(s) unfinished" in res.stderr and "regbench sweep --resume" in res.stderr
    command = json.loads((sweep_dir / "run.json").read_text())["resume_command"]  # the folder's own
    assert f"`{command} --success 'rre_deg<0'` runs the magnitudes they need" in res.stderr
    strict = pd.read_csv(tmp_path / "strict" / "breakdown.csv")
    assert not strict["finished"].any()
    assert (tmp_path / "strict" / "plots" / "success_vs_magnitude.png").is_file()
    assert (tmp_path / "strict" / "summary.csv").is_file()
