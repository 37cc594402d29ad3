"""The docs name files that exist: every `path/like/this.py` in README.md and docs/*.md that starts at a
folder of the repository (or of the harness) resolves, so a moved or renamed module cannot leave a stale
reference (docs/algorithms.md once named datasets/shapes.py and methods/_gs/adam.py after they moved)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Where a doc's relative path may start: the repository's folders, and the harness's, whose modules the
#: docs name relative to regbench/harness/ (``run/plan.py``) or its run/ room (``executors/local.py``).
BASES = {
    **{name: ROOT for name in ("regbench", "methods", "datasets", "tests", "bench", "studies", "docs")},
    **{name: ROOT / "regbench" for name in ("harness", "cli", "cleaning", "torchops")},
    "executors": ROOT / "regbench" / "harness" / "run",
    **{
        room: ROOT / "regbench" / "harness"
        for room in ("spec", "run", "stats", "report", "campaigns", "train")
    },
    "gen": ROOT / "datasets",
    "ogupcr": ROOT / "methods",
}
PATH = re.compile(r"`([A-Za-z0-9_.-]+(?:/[A-Za-z0-9_.-]+)+\.(?:py|toml|md|json|txt))`")


def _named_paths() -> list[tuple[str, str]]:
    found = []
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for match in PATH.finditer(doc.read_text()):
            path = match.group(1)
            if path.split("/", 1)[0] in BASES:
                found.append((doc.name, path))
    return found


def test_every_repository_path_the_docs_name_exists() -> None:
    named = _named_paths()
    assert len(named) > 50  # the pattern does find the docs' paths
    missing = [(doc, path) for doc, path in named if not (BASES[path.split("/", 1)[0]] / path).exists()]
    assert missing == []
