"""The dobsym exception family, one error policy for the whole package.

Every error dobsym raises for bad input is a :class:`DobsymError`, and each is also the builtin
that fits its meaning, so ``except ValueError`` / ``except TypeError`` in a user's script keeps
working:

==========================  =====================================================  ==============
error                       raised for                                             also a
==========================  =====================================================  ==============
:class:`ModelError`         bad data: shapes, non-finite values, a bad operating   ValueError
                            point, a value outside its admissible range
:class:`OptionError`        a bad option: a keyword outside its closed set, a      ValueError
                            setting out of range, options that conflict
:class:`ArgumentTypeError`  an argument of the wrong kind (not a DisturbedModel,   TypeError
                            not an ESO, not callable, ...)
:class:`DesignError`        a violated design assumption: not stabilizable, not    ValueError
                            observable, LMI infeasible, an unstable sampled loop
:class:`SolverError`        a numerical solver (IPOPT, Clarabel, an integrator)    RuntimeError
                            failed; ``status`` carries its status
:class:`CBuildError`        building or running the generated C failed             RuntimeError
==========================  =====================================================  ==============

A message names the argument and the problem: ``"Bw must have 3 rows (n = 3); got shape (2, 1)"``.
"""

from __future__ import annotations

__all__ = ["ArgumentTypeError", "CBuildError", "DesignError", "DobsymError", "ModelError",
           "OptionError", "SolverError"]


class DobsymError(Exception):
    """Base class of every error raised by dobsym."""


class ModelError(DobsymError, ValueError):
    """Bad data: wrong shapes, non-finite entries, a bad operating point or value."""


class OptionError(DobsymError, ValueError):
    """A bad option: a keyword outside its closed set or range, or conflicting options."""


class ArgumentTypeError(DobsymError, TypeError):
    """An argument of the wrong kind (e.g. ``eso`` that is not an :class:`~dobsym.ESO`)."""


class DesignError(DobsymError, ValueError):
    """A design assumption is violated (not stabilizable, not observable, LMI infeasible, ...)."""


class SolverError(DobsymError, RuntimeError):
    """A numerical solver (IPOPT, Clarabel, ...) failed; ``status`` carries its return status."""

    def __init__(self, message: str, status: object = None) -> None:
        super().__init__(message)
        self.status = status


class CBuildError(DobsymError, RuntimeError):
    """Building or running the generated C failed; ``status`` is the exit status, ``log`` the
    compiler/program output."""

    def __init__(self, message: str, status: object = None, log: str = "") -> None:
        super().__init__(message)
        self.status = status
        self.log = log
