"""The dobsym exception family.

Each error is tied to the builtin that fits its meaning, so ``except ValueError`` in a user's
script keeps catching bad input, and ``except RuntimeError`` keeps catching solver failures.
"""

from __future__ import annotations


class DobsymError(Exception):
    """Base class of every error raised by dobsym."""


class ModelError(DobsymError, ValueError):
    """A model is malformed: wrong shapes, non-finite entries, a bad operating point."""


class DesignError(DobsymError, ValueError):
    """A design assumption is violated (not stabilizable, not observable, LMI infeasible, ...)."""


class SolverError(DobsymError, RuntimeError):
    """A numerical solver (IPOPT, Clarabel, ...) failed; ``status`` carries its return status."""

    def __init__(self, message: str, status: object = None) -> None:
        super().__init__(message)
        self.status = status
