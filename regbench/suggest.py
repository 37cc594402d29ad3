"""The one "did you mean" hint for an unknown name, shared by every parser that checks names.

Core (stdlib only), so the core parsers (perturbations, success rules) and the harness (registry,
preprocessing, specs) word the hint alike.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(word: str, options: Iterable[str]) -> str:
    """A hint for an unknown ``word``: ``"did you mean 'x'? (one of a, b, c)"``, else ``"one of a, b, c"``.

    ``options`` may be any iterable of names (a dict gives its keys); their order is kept in the list.
    The closest option needs a similarity ratio of at least 0.6 (difflib's default) to be suggested.
    """
    names = [str(o) for o in options]
    listed = f"one of {', '.join(names)}" if names else "nothing is registered"
    close = difflib.get_close_matches(str(word), names, n=1)
    return f"did you mean {close[0]!r}? ({listed})" if close else listed
