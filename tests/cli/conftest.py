"""Helpers for end-to-end CLI tests: run ``regbench`` as a user would, in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest


def regbench_argv(*args: str) -> list[str]:
    """The command line of the installed ``regbench`` console script (same interpreter as the tests)."""
    script = Path(sys.executable).with_name("regbench")
    if script.exists():
        return [str(script), *args]
    return [sys.executable, "-c", "import sys; from regbench.cli.main import main; sys.exit(main())", *args]


RunCli = Callable[..., subprocess.CompletedProcess]


@pytest.fixture
def cli(tmp_path: Path) -> RunCli:
    """Run ``regbench ARGS`` in ``tmp_path`` (outside the repository); returns the completed process.

    No time limit by default: a busy machine is slow, not wrong (pytest's own timeout, if any, applies).
    """

    def run(
        *args: str, env: dict[str, str] | None = None, timeout: float | None = None
    ) -> subprocess.CompletedProcess:
        full_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        full_env["COLUMNS"] = "200"
        full_env.update(env or {})
        return subprocess.run(
            regbench_argv(*args), cwd=tmp_path, env=full_env, capture_output=True, text=True, timeout=timeout
        )

    return run


def run_dirs(root: Path) -> list[Path]:
    """Run folders under a results root, oldest first (the ``latest`` link excluded)."""
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.is_symlink())
