"""The errors regbench raises on purpose.

Every error a user can cause is a :class:`RegbenchError`: the CLI prints its message and hint on one line
and exits 1. Anything else is a bug, and the CLI writes its traceback to the run log and exits 2.
"""

from __future__ import annotations


class RegbenchError(Exception):
    """A known, user-facing error: one line of message plus an optional hint."""

    def __init__(self, message: str, *, hint: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.hint = hint

    def __str__(self) -> str:
        return self.message if not self.hint else f"{self.message} (hint: {self.hint})"


class InvalidInputError(RegbenchError, ValueError):
    """A point cloud, pair or transform that fails validation; the message names the field."""


class ConfigError(RegbenchError, ValueError):
    """A bad flag, config file, parameter or spec string, detected before any job runs."""


class UnknownNameError(ConfigError, KeyError):
    """A registrar, dataset, preset or metric name that is not registered ("did you mean" in the hint)."""

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return RegbenchError.__str__(self)


class DatasetError(RegbenchError):
    """A dataset that cannot be opened at all (missing root, unreadable index file)."""


class PairLoadError(RegbenchError):
    """One pair that cannot be loaded; the runner records it as ``skipped`` and goes on.

    ``path`` names the offending file (or ``field`` the offending field) so the warning can say which.
    """

    def __init__(
        self, message: str, *, path: str | None = None, field: str | None = None, hint: str | None = None
    ) -> None:
        super().__init__(message, hint=hint)
        self.path = path
        self.field = field
