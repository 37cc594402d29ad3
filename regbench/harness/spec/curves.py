"""One breakdown curve of a sweep (:class:`Curve`): the quantity it varies, its axis and sign, and the
perturbation cell of each magnitude. A leaf below :mod:`regbench.harness.stats.sweep` (the adaptive plan) and
:mod:`regbench.harness.stats.breakdown_ci` (the breakdown intervals), which both read curves.
"""

from __future__ import annotations

from dataclasses import dataclass

UNITS = {
    "rotation": "deg",
    "translation": "scale",
    "noise": "scale",
    "outliers": "ratio",
    "points": "points",
    "overlap": "ratio",
}


@dataclass(frozen=True)
class Curve:
    """One success-vs-magnitude curve: ``quantity`` (rotation, translation, …), an axis, a sign."""

    quantity: str
    axis: str = ""  # x | y | z for per-axis curves, "" for a random axis / direction
    sign: int = 1

    @property
    def name(self) -> str:
        """``rx+``, ``tz-``, or the varied quantity (``rotation``, ``noise``, …)."""
        if self.axis:
            return f"{self.quantity[0]}{self.axis}{'+' if self.sign > 0 else '-'}"
        return self.quantity

    @property
    def unit(self) -> str:
        return UNITS[self.quantity]

    def cell(self, m: float) -> str:
        """The perturbation spec of magnitude ``m`` on this curve."""
        value = self.sign * m
        if self.quantity == "rotation":
            return f"rotate={value:g}" + (f",rotate_axis={self.axis}" if self.axis else "")
        if self.quantity == "translation":
            return f"translate={value:g}" + (f",translate_dir={self.axis}" if self.axis else "")
        if self.quantity == "points":
            return f"points={int(m)}"
        return f"{self.quantity}={m:g}"
