"""Checks for generator options shared by the built-in datasets: one ConfigError line naming the dataset
and the option.

Every size a generator takes is bounded, and refused before anything is allocated, with the limit and
the reason: a dataset is opened in the run's own process (to plan its jobs) before any worker, and so
before any ``--max-memory``, exists. :data:`MAX_PAIRS` bounds what that process holds (pair ids, jobs);
each generator bounds its clouds by what one pair costs it to generate (measured, in its module).
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

from regbench.errors import ConfigError

#: Most pairs a generator declares: their ids, and the run's jobs (pairs × registrars × cells …), are
#: built in memory before any job runs.
MAX_PAIRS = 100_000
WHY_PAIRS = "the run plans every pair's jobs in memory before it starts"


def ranged_option(
    dataset: str,
    name: str,
    value: object,
    *,
    integer: bool = False,
    low: float = 0.0,
    high: float = math.inf,
    at_most: float | None = None,
    why: str = "",
) -> Any:
    """``value`` checked to lie in [low, high) (an int when ``integer``, bools refused), else a ConfigError
    ``"<dataset>: <name> must be …"``; with ``at_most``, also ≤ that size (the error says ``why``).
    Returns the value as int or float."""
    kind = Integral if integer else Real
    if isinstance(value, bool) or not isinstance(value, kind) or not (low <= value < high):
        what = "an integer" if integer else "a number"
        raise ConfigError(f"{dataset}: {name} must be {what} in [{low}, {high}), got {value!r}")
    if at_most is not None:
        size_limit(dataset, name, value, at_most, why)
    return int(value) if integer else float(value)


def integer_option(
    dataset: str,
    name: str,
    value: object,
    minimum: int,
    *,
    digit_strings: bool = False,
    at_most: int | None = None,
    why: str = "",
) -> int:
    """``value`` as an int ≥ ``minimum`` (bools refused; with ``digit_strings`` a decimal string such as
    ``"20"`` too), else a ConfigError ``"<dataset>: <name> must be an integer ≥ …"``; with ``at_most``,
    also ≤ that size (the error says ``why``)."""
    if digit_strings and isinstance(value, str) and value.strip().isdigit():
        value = int(value.strip())
    if isinstance(value, bool) or not isinstance(value, Integral) or int(value) < minimum:
        raise ConfigError(f"{dataset}: {name} must be an integer ≥ {minimum}, got {value!r}")
    if at_most is not None:
        size_limit(dataset, name, value, at_most, why)
    return int(value)


def size_limit(dataset: str, name: str, value: Any, limit: float, why: str) -> None:
    """ConfigError ``"<dataset>: <name> must be ≤ <limit>, got <value> (<why>)"`` when over the limit."""
    if value > limit:
        limit_text = f"{limit:g}" if isinstance(limit, float) else str(limit)
        raise ConfigError(
            f"{dataset}: {name} must be ≤ {limit_text}, got {value!r}" + (f" ({why})" if why else "")
        )


def pairs_option(dataset: str, value: object, *, digit_strings: bool = False) -> int:
    """The common ``pairs`` option of a generator: an integer in [1, :data:`MAX_PAIRS`]."""
    return integer_option(
        dataset, "pairs", value, 1, digit_strings=digit_strings, at_most=MAX_PAIRS, why=WHY_PAIRS
    )


def pair_count_limit(dataset: str, count: int, made_of: str) -> None:
    """ConfigError when the options together declare more than :data:`MAX_PAIRS` pairs (``made_of``
    says which options multiply, e.g. ``"epochs·(epochs − 1)"``)."""
    if count > MAX_PAIRS:
        raise ConfigError(
            f"{dataset}: {made_of} = {count} pairs, over the limit of {MAX_PAIRS} ({WHY_PAIRS})",
            hint="give pairs = N to take the first N, or fewer of them",
        )
