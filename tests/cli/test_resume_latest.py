"""``--resume results/latest`` (the link, not the folder) leaves ``latest`` pointing at the run: it had
made the link point at itself, and every later ``report results/latest`` crashed on the loop."""

from __future__ import annotations

from pathlib import Path

import pytest

from regbench.cli.main import main

from .conftest import run_dirs

COMMANDS = {
    "run": ("run", "--methods", "identity", "--pairs", "2", "--points", "300", "--in-process", "--quiet"),
    "sweep": (
        "sweep", "--methods", "identity", "--vary", "rotation", "--pairs", "2", "--points", "300",
        "--in-process", "--quiet", "--max-jobs", "4",
    ),
}  # fmt: skip


@pytest.mark.parametrize("command", list(COMMANDS))
def test_resuming_through_the_latest_link_keeps_it_on_the_run(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main([*COMMANDS[command], "--out", "results"]) == 0
    (run_dir,) = run_dirs(tmp_path / "results")
    latest = tmp_path / "results" / "latest"
    more = ["--max-jobs", "6"] if command == "sweep" else []
    assert main([command, "--resume", "results/latest", "--quiet", *more]) == 0
    assert latest.is_symlink() and latest.resolve() == run_dir.resolve()
    assert main(["report", "results/latest", "--format", "csv"]) == 0
