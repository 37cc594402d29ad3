"""How many modules a record crosses on its way from the CLI to the store.

    python bench/crossings.py [--in-process] [-- REGBENCH ARGS...]

Runs ``regbench run`` (default: ``--methods identity --pairs 1 --points 200 --ci 0``) in this process and
takes the call stack at the first ``RecordStore.add``. The stack's regbench frames, from the CLI's
``main`` down to ``add``, are grouped into *stays*: runs of consecutive frames in one file. It prints each
stay and then one line: ``N stays in F files, R returns to a file already left``, where ``N = F + R``.
Frames of other packages (typer, click, the standard library) are left out, so the count is about
regbench's own layering. With the default executor the record is written in the parent, after a worker
ran the job; ``--in-process`` walks the in-process executor's path instead.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import io
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OURS = {"regbench", "methods", "datasets"}  # the project's packages (not bench/, not a .venv inside it)
DEFAULT = ["--methods", "identity", "--pairs", "1", "--points", "200", "--ci", "0", "--quiet"]


def record_store() -> type:
    """The store class, where this checkout keeps it (the harness before its rooms held it flat)."""
    try:
        from regbench.harness.run.store import RecordStore
    except ImportError:
        from regbench.harness.store import RecordStore  # type: ignore[no-redef]
    return RecordStore


def _repo_path(filename: str) -> str:
    return Path(filename).resolve().relative_to(ROOT).as_posix()


def stack_at_first_add(args: list[str]) -> list[tuple[str, str]]:
    """(file relative to the repository, function) of each regbench frame at the first store write,
    outermost first."""
    from regbench.cli.main import main

    RecordStore = record_store()

    taken: list[tuple[str, str]] = []
    add = RecordStore.add

    def watched(self: RecordStore, record: object) -> None:
        if not taken:
            for frame in reversed(inspect.stack()[1:]):
                path = Path(frame.filename).resolve()
                if path.is_relative_to(ROOT) and path.relative_to(ROOT).parts[0] in OURS:
                    taken.append((path.relative_to(ROOT).as_posix(), frame.function))
            taken.append((_repo_path(add.__code__.co_filename), "add"))
        add(self, record)

    RecordStore.add = watched  # type: ignore[method-assign]
    try:
        with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
            code = main(["run", *args, "--out", out])
    finally:
        RecordStore.add = add  # type: ignore[method-assign]
    if code != 0 or not taken:
        raise SystemExit(f"regbench run {' '.join(args)} exited {code} before any record was written")
    return taken


def timeline(args: list[str]) -> list[str]:
    """The file of the regbench frame running at each moment, from ``main`` to the first store write,
    with repeats collapsed: the walk a reader follows through the code (calls and their returns)."""
    from regbench.cli.main import main

    add = record_store().add

    walk: list[str] = []
    done = False

    def ours(frame: object) -> str | None:
        while frame is not None:
            path = Path(frame.f_code.co_filename)  # type: ignore[attr-defined]
            if path.is_absolute() and path.is_relative_to(ROOT) and path.relative_to(ROOT).parts[0] in OURS:
                return path.relative_to(ROOT).as_posix()
            frame = frame.f_back  # type: ignore[attr-defined]
        return None

    def profile(frame: object, event: str, arg: object) -> None:
        nonlocal done
        if done or event not in ("call", "return"):
            return
        code = frame.f_code  # type: ignore[attr-defined]
        if event == "call" and code is add.__code__:
            walk.append(_repo_path(code.co_filename))
            done = True
            return
        here = ours(frame if event == "call" else frame.f_back)  # type: ignore[attr-defined]
        if here is not None and (not walk or walk[-1] != here):
            walk.append(here)

    sys.setprofile(profile)
    try:
        with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
            main(["run", *args, "--out", out])
    finally:
        sys.setprofile(None)
    return walk


def stays(frames: list[tuple[str, str]]) -> list[tuple[str, list[str]]]:
    """Consecutive frames of one file, as (file, functions)."""
    grouped: list[tuple[str, list[str]]] = []
    for file, function in frames:
        if grouped and grouped[-1][0] == file:
            grouped[-1][1].append(function)
        else:
            grouped.append((file, [function]))
    return grouped


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--in-process", action="store_true", help="walk the in-process executor's path")
    parser.add_argument("args", nargs="*", help="regbench run's arguments (after --)")
    ns = parser.parse_args()
    args = (ns.args or DEFAULT) + (["--in-process"] if ns.in_process else [])
    grouped = stays(stack_at_first_add(args))
    seen: set[str] = set()
    returns = 0
    for file, functions in grouped:
        again = file in seen
        returns += again
        seen.add(file)
        print(f"{'↩ ' if again else '  '}{file}: {' → '.join(functions)}")
    print(f"stack at the first write: {len(grouped)} stays in {len(seen)} files, {returns} returns")
    walk = timeline(args)
    files = set(walk)
    print(
        f"walk from main to the first write: {len(walk)} stays in {len(files)} files, "
        f"{len(walk) - len(files)} returns to a file already left"
    )


if __name__ == "__main__":
    sys.exit(main())
