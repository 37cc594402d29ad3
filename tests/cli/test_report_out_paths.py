"""``report --html DIR`` / ``report --out DIR`` into a place that cannot be written: one line naming the
path, exit 1, before anything is printed. The tests run as root, for whom ``chmod`` blocks nothing, so
every case is one that refuses root too: /proc and /sys, a file in the way, a name too long for the
file system, and a file the report writes (or a folder it makes) already there as the other kind."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from .conftest import RunCli, run_dirs

RUN = ("run", "--methods", "identity", "--pairs", "2", "--points", "300", "--in-process", "--quiet")


def _file(path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("in the way\n")


def _folder(path: Path) -> None:
    path.mkdir(parents=True)


#: case → (the path given, relative to tmp_path unless absolute; what to put in the way first)
Setup = Callable[[Path], None]
COMMON: dict[str, tuple[str, Setup | None]] = {
    "under-proc": ("/proc/regbench-no-such-folder", None),
    "under-sys": ("/sys/regbench-no-such-folder", None),
    "parent-is-a-file": ("a-file/page", lambda t: _file(t / "a-file")),
    "is-a-file": ("a-file", lambda t: _file(t / "a-file")),
    "name-too-long": ("n" * 300, None),
}
HTML_ONLY: dict[str, tuple[str, Setup | None]] = {
    "index-is-a-folder": ("page", lambda t: _folder(t / "page" / "index.html")),
    "img-is-a-file": ("page", lambda t: _file(t / "page" / "img")),
}
OUT_ONLY: dict[str, tuple[str, Setup | None]] = {
    "summary-is-a-folder": ("page", lambda t: _folder(t / "page" / "summary.csv")),
}
CASES = [("--html", c, *v) for c, v in {**COMMON, **HTML_ONLY}.items()]
CASES += [("--out", c, *v) for c, v in {**COMMON, **OUT_ONLY}.items()]


@pytest.mark.parametrize(("flag", "case", "given", "setup"), CASES, ids=[f"{f}-{c}" for f, c, *_ in CASES])
def test_an_unwritable_output_path_is_one_line_naming_it(
    flag: str, case: str, given: str, setup: Setup | None, cli: RunCli, tmp_path: Path
) -> None:
    if given.startswith("/sys") and not Path("/sys").is_dir():
        pytest.skip("no /sys here")
    assert cli(*RUN).returncode == 0
    (run,) = run_dirs(tmp_path / "results")
    if setup is not None:
        setup(tmp_path)
    res = cli("report", str(run), "--format", "csv", flag, given)
    assert res.returncode == 1, res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith(f"error: {flag} {given}: "), line
    assert res.stdout == ""  # refused before the table is printed
    assert not (tmp_path / "regbench-crash.log").exists()


def test_a_write_that_fails_past_the_checks_is_one_line_naming_the_file(cli: RunCli, tmp_path: Path) -> None:
    """``img/run0`` is a file: the folder checks pass, making the run's picture folder fails."""
    assert cli(*RUN).returncode == 0
    (run,) = run_dirs(tmp_path / "results")
    _file(tmp_path / "page" / "img" / "run0")
    res = cli("report", str(run), "--format", "csv", "--html", "page")
    assert res.returncode == 1, res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error: --html page: cannot write page/img/run0"), line
    assert not (tmp_path / "regbench-crash.log").exists()
