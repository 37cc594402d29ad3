"""``regbench compare`` and its regression gate end to end, on small real runs."""

from __future__ import annotations

import io
import shutil
from pathlib import Path

import pandas as pd

from .conftest import RunCli, run_dirs

RUN = ("run", "--points", "300", "--quiet")


def compare_csv(cli: RunCli, *args: str) -> pd.DataFrame:
    res = cli("compare", *args, "--format", "csv", "--resamples", "500")
    assert res.returncode == 0, res.stderr
    return pd.read_csv(io.StringIO(res.stdout))


def test_compare_and_gate(cli: RunCli, tmp_path: Path) -> None:
    assert cli(*RUN, "--pairs", "12", "--methods", "identity,icp").returncode == 0
    # The same registrar label made worse by construction: ICP stopped after one iteration (a gate
    # measures a change of params; a registrar dropped from the new run would be refused before any rule).
    worse_args = ("--methods", "identity,icp", "--param", "icp.max_iteration=1")
    assert cli(*RUN, "--pairs", "12", *worse_args).returncode == 0
    old, worse = run_dirs(tmp_path / "results")
    same = shutil.copytree(old, tmp_path / "same")  # identical records under another run name

    within = compare_csv(cli, str(old), "--baseline", "identity", "--metric", "success")
    (icp,) = within.to_dict("records")
    assert icp["registrar"] == "icp" and icp["test"] == "mcnemar"
    assert icp["diff"] > 0 and icp["diff_lo"] > 0 and icp["significant"]

    identical = compare_csv(cli, str(old), str(same))
    assert set(identical["registrar"]) == {"identity", "icp"}
    assert (identical[["diff", "diff_lo", "diff_hi"]] == 0).all().all()
    assert (identical["p"] == 1).all() and not identical["significant"].any()

    rules = "success>-0.02,rre_deg_median<+10%"
    passed = cli("compare", str(old), str(same), "--gate", rules)
    assert passed.returncode == 0, passed.stderr
    lines = passed.stdout.splitlines()
    assert len(lines) == 4 and all(line.startswith("PASS ") for line in lines)  # 2 rules × 2 registrars

    failed = cli("compare", str(old), str(worse), "--gate", rules)
    assert failed.returncode == 1
    identity_lines = [line for line in failed.stdout.splitlines() if "[identity]" in line]
    assert len(identity_lines) == 2 and all(line.startswith("PASS ") for line in identity_lines)
    success_line, rre_line = (line for line in failed.stdout.splitlines() if "[icp]" in line)
    assert success_line.startswith("FAIL success>-0.02 [icp]: new − old = -0.")
    assert "significantly below -0.02" in success_line
    assert rre_line.startswith("FAIL rre_deg_median<+10% [icp]: new/old − 1 = +")
    assert "significantly above +10%" in rre_line


def test_bad_gate_rules_and_usage_say_what_is_wrong_in_one_line(cli: RunCli, tmp_path: Path) -> None:
    assert cli(*RUN, "--pairs", "2", "--methods", "identity").returncode == 0
    (run,) = run_dirs(tmp_path / "results")
    for args, says in (
        ((str(run), str(run), "--gate", "success>>-0.02"), "gate rule 'success>>-0.02' is not of the form"),
        ((str(run), str(run), "--gate", "rre_deg_median>-10%"), "gate rule 'rre_deg_median>-10%'"),
        ((str(run), "--gate", "success>-0.02"), "--gate compares two runs"),
        ((str(run),), "needs --baseline LABEL"),
        ((str(run), "--baseline", "icp"), "--baseline 'icp' is neither a registrar"),
        ((str(run), "--baseline", "identity", "--ci", "95"), "--ci 95.0 is not a confidence level"),
    ):
        res = cli("compare", *args)
        assert res.returncode == 1, args
        (line,) = res.stderr.strip().splitlines()
        assert line.startswith("error: ") and says in line, line
