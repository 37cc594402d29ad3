"""The regression gate refuses a broken or mismatched run on either side, one line per reason, exit 1.

Every side condition is a real run of ``regbench run`` (4 pairs × identity, icp; in-process): a Ctrl-C
(a real SIGINT, sent from the store path after the third record), a harness crash and a RegbenchError
mid-run (the store's ``add`` raising, as tests/cli/test_lifecycle.py stages them), a real SIGKILL (the
test-only hook of tests/cli/test_kill_resume.py), a killed run whose lock a live process holds (still
being written), and runs with another seed, pair count, point count, dataset, dataset option,
perturbation, repeat count, preprocessing or registrar set. Only "status says complete but records are
missing" has no real cause and is made by editing run.json of an interrupted run.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import pytest

from regbench.cli.main import main
from regbench.errors import ConfigError
from regbench.harness.run.session import RunLock
from regbench.harness.run.store import RecordStore

from .conftest import RunCli, kill_after_env, regbench_argv, run_dirs

BASE = ("--methods", "identity,icp", "--pairs", "4", "--points", "300", "--in-process", "--quiet")
RULES = "success>-0.02,rre_deg_median<+10%"
GATE = ("--gate", RULES, "--success", "synthetic", "--resamples", "200")

#: condition → (how its run differs from the reference, what its FAIL line says)
MISMATCHES = {
    "seed": (("--seed", "1"), "the runs differ in seed: "),
    "pairs": (("--pairs", "5"), "the runs differ in pairs: "),
    "points": (("--points", "400"), "the runs differ in points: "),
    "dataset": (("--dataset", "tof"), "the runs differ in dataset: "),
    "dataset-option": (("--config", "families.toml"), "the runs differ in dataset option families: "),
    "perturbation": (("--perturb", "rotate=0..10"), "the runs differ in perturbation cells: "),
    "repeats": (("--repeats", "2"), "the runs differ in repeats: "),
    "preprocessing": (("--preprocess", "voxel:size=0.02"), "the runs differ in preprocessing: "),
}
INCOMPLETE = {
    "incomplete": "is incomplete: its status says complete but 3 of 8 planned jobs recorded",
    "interrupted": "is incomplete: interrupted; 3 of 8 planned jobs recorded",
    "failed": "is incomplete: failed; 2 of 8 planned jobs recorded",
    "crashed": "is incomplete: crashed (the traceback is in ",
    "killed": "is incomplete: stopped: run.json says running but no process writes it",
    "running": "is incomplete: still running (being written by regbench process ",
}


def _run(root: Path, name: str, *args: str) -> Path:
    """``regbench run`` (the reference's flags, then ``args``) into ``root/name``; its run folder."""
    code = main(["run", *BASE, *args, "--out", str(root / name)])
    (run_dir,) = run_dirs(root / name)
    assert code in (0, 1, 2, 130), code
    return run_dir


def _add_then(monkeypatch: pytest.MonkeyPatch, after: int, act) -> None:
    """Make the store's ``add`` call ``act()`` right after its ``after``-th record."""
    calls, add = itertools.count(1), RecordStore.add

    def patched(self: RecordStore, record) -> None:
        add(self, record)
        if next(calls) == after:
            act()

    monkeypatch.setattr(RecordStore, "add", patched)


def _raise(exc: Exception):
    def act() -> None:
        raise exc

    return act


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("gate")
    (root / "families.toml").write_text('[dataset]\nname = "synthetic"\nfamilies = "primitives"\n')
    cwd = os.getcwd()
    os.chdir(root)  # --config families.toml
    try:
        out = {"reference": _run(root, "reference")}
        out["copy"] = Path(shutil.copytree(out["reference"], root / "copy" / out["reference"].name))
        for name, (args, _) in MISMATCHES.items():
            out[name] = _run(root, name, *args)
        out["icp-only"] = _run(root, "icp-only", "--methods", "icp")
        for name, act, after in (
            ("interrupted", lambda: os.kill(os.getpid(), signal.SIGINT), 3),
            ("crashed", _raise(RuntimeError("a stand-in for a harness bug")), 2),
            ("failed", _raise(ConfigError("a stand-in for a bad input found mid-run")), 2),
        ):
            with pytest.MonkeyPatch.context() as m:
                _add_then(m, after, act)
                out[name] = _run(root, name)
    finally:
        os.chdir(cwd)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | kill_after_env(3)
    argv = regbench_argv("run", *BASE, "--out", str(root / "killed"))
    assert subprocess.run(argv, env=env, capture_output=True).returncode == -signal.SIGKILL
    (out["killed"],) = run_dirs(root / "killed")
    out["running"] = Path(shutil.copytree(out["killed"], root / "running" / out["killed"].name))
    out["incomplete"] = Path(shutil.copytree(out["interrupted"], root / "edited" / out["interrupted"].name))
    info = json.loads((out["incomplete"] / "run.json").read_text())
    (out["incomplete"] / "run.json").write_text(json.dumps({**info, "status": "complete"}))
    for name, status in (("interrupted", "interrupted"), ("crashed", "crashed"), ("failed", "failed")):
        assert json.loads((out[name] / "run.json").read_text())["status"] == status
    assert json.loads((out["killed"] / "run.json").read_text())["status"] == "running"
    return out


def _rule_lines(stdout: str) -> list[str]:
    """The lines of the gate's rules (``PASS|FAIL RULE [registrar]: …``), not its side checks."""
    return [line for line in stdout.splitlines() if re.match(r"(PASS|FAIL) \S+ \[[^\]]+\]: ", line)]


CASES = [(c, side) for c in [*INCOMPLETE, *MISMATCHES] for side in ("base", "new")]


@pytest.mark.parametrize(("condition", "side"), CASES, ids=[f"{c}-{s}" for c, s in CASES])
def test_a_broken_or_mismatched_side_fails_the_gate_with_its_reason(
    condition: str, side: str, runs: dict[str, Path], cli: RunCli
) -> None:
    broken, reference = runs[condition], runs["reference"]
    base, new = (broken, reference) if side == "base" else (reference, broken)
    lock = RunLock(broken) if condition == "running" else None  # a live writer holds it
    try:
        kind = "incomplete" if condition in INCOMPLETE else "mismatch"
        says = (
            f"{side} run {broken} {INCOMPLETE[condition]}"
            if kind == "incomplete"
            else MISMATCHES[condition][1]
        )
        flag, other = ("--allow-incomplete", "--allow-mismatch")[:: 1 if kind == "incomplete" else -1]

        refused = cli("compare", str(base), str(new), *GATE)
        assert refused.returncode == 1, refused.stderr
        reasons = [line for line in refused.stdout.splitlines() if says in line]
        assert len(reasons) == 1, refused.stdout
        assert reasons[0].startswith("FAIL ") and reasons[0].endswith(f"({flag} gates it anyway)")
        assert not _rule_lines(refused.stdout)  # no rule is evaluated on a run that is no fair comparison

        wrong_flag = cli("compare", str(base), str(new), *GATE, other)
        assert wrong_flag.returncode == 1 and reasons[0] in wrong_flag.stdout  # each flag allows its kind

        allowed = cli("compare", str(base), str(new), *GATE, flag)
        assert says not in allowed.stdout
        warnings = [line for line in allowed.stderr.splitlines() if says in line]
        assert len(warnings) == 1 and warnings[0].startswith("warning: "), allowed.stderr
        assert warnings[0].endswith(f"(gated anyway: {flag})")
        assert _rule_lines(allowed.stdout), allowed.stdout + allowed.stderr  # the rules ran
    finally:
        if lock is not None:
            lock.release()


def test_a_registrar_missing_from_the_new_run_fails_one_added_to_it_does_not(
    runs: dict[str, Path], cli: RunCli
) -> None:
    dropped = cli("compare", str(runs["reference"]), str(runs["icp-only"]), *GATE)
    assert dropped.returncode == 1
    assert "FAIL registrar identity of the base run is not in the new run" in dropped.stdout
    allowed = cli("compare", str(runs["reference"]), str(runs["icp-only"]), *GATE, "--allow-mismatch")
    assert allowed.returncode == 0 and len(_rule_lines(allowed.stdout)) == 2  # 2 rules × icp
    assert "warning: registrar identity of the base run is not in the new run" in allowed.stderr

    added = cli("compare", str(runs["icp-only"]), str(runs["reference"]), *GATE)
    assert added.returncode == 0, added.stdout
    assert len(_rule_lines(added.stdout)) == 2 and "warning" not in added.stderr


def test_two_complete_runs_of_one_config_pass_with_no_warning(runs: dict[str, Path], cli: RunCli) -> None:
    res = cli("compare", str(runs["reference"]), str(runs["copy"]), *GATE)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert len(lines) == 4 and all(line.startswith("PASS ") for line in lines)
    assert "warning" not in res.stderr


def test_a_plain_compare_warns_of_an_incomplete_run_and_the_allow_flags_need_gate(
    runs: dict[str, Path], cli: RunCli
) -> None:
    res = cli("compare", str(runs["interrupted"]), "--baseline", "identity", "--resamples", "200")
    assert res.returncode == 0
    assert f"warning: the run {runs['interrupted']} {INCOMPLETE['interrupted']}" in res.stderr
    bad = cli("compare", str(runs["reference"]), str(runs["copy"]), "--allow-incomplete")
    assert bad.returncode == 1 and "are options of --gate" in bad.stderr
