"""Checks for generator options shared by the built-in datasets: one ConfigError line naming the dataset
and the option."""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

from regbench.errors import ConfigError


def ranged_option(
    dataset: str,
    name: str,
    value: object,
    *,
    integer: bool = False,
    low: float = 0.0,
    high: float = math.inf,
) -> Any:
    """``value`` checked to lie in [low, high) (an int when ``integer``, bools refused), else a ConfigError
    ``"<dataset>: <name> must be …"``. Returns the value as int or float."""
    kind = Integral if integer else Real
    if isinstance(value, bool) or not isinstance(value, kind) or not (low <= value < high):
        what = "an integer" if integer else "a number"
        raise ConfigError(f"{dataset}: {name} must be {what} in [{low}, {high}), got {value!r}")
    return int(value) if integer else float(value)


def integer_option(
    dataset: str, name: str, value: object, minimum: int, *, digit_strings: bool = False
) -> int:
    """``value`` as an int ≥ ``minimum`` (bools refused; with ``digit_strings`` a decimal string such as
    ``"20"`` too), else a ConfigError ``"<dataset>: <name> must be an integer ≥ …"``."""
    if digit_strings and isinstance(value, str) and value.strip().isdigit():
        value = int(value.strip())
    if isinstance(value, bool) or not isinstance(value, Integral) or int(value) < minimum:
        raise ConfigError(f"{dataset}: {name} must be an integer ≥ {minimum}, got {value!r}")
    return int(value)
