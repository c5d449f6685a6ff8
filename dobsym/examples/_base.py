"""Common container for the thesis case studies."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ..feedback import DOBC
from ..model import DisturbedModel, Linearization, NonlinearPlant, linearize

__all__ = ["CaseStudy", "comparison_gains", "freeze_params", "progress_or_silent"]


def _silent(fraction: float, message: str = "") -> None:
    """The progress callback of a study run without one."""


def progress_or_silent(
    progress: Callable[[float, str], None] | None,
) -> Callable[[float, str], None]:
    """``progress`` itself, or a callback that reports nothing when it is None."""
    if progress is None:
        return _silent
    return progress


def freeze_params(params: Mapping[str, float]) -> Mapping[str, float]:
    return MappingProxyType(dict(params))


@dataclass(frozen=True, eq=False, kw_only=True)
class CaseStudy(NonlinearPlant):
    """A thesis case study: the design model, its parameters and the nonlinear plant.

    A case study *is* the :class:`~dobsym.NonlinearPlant` that :func:`dobsym.simulate` runs:
    ``rhs`` (also ``plant``) is the simulation plant, ``measure`` = g(x) - g(x_op) and
    ``output`` = h(x) - h(x_op) are in the design model's coordinates.

    Attributes
    ----------
    name : str
        Short name ("maglev", "glucose", ...).
    model : DisturbedModel
        The LTI disturbed model used for design (obtained by :func:`dobsym.linearize` of
        ``f`` at the operating point).
    params : Mapping[str, float]
        The table values of the thesis (read-only).
    f : casadi.Function
        The nonlinear disturbed model ``(x, u, w) -> x'`` that ``model`` linearizes
        (w: the unknown disturbance inputs of the design model, zero at the operating point).
    g, h : casadi.Function
        Measured and controlled outputs ``x -> y`` and ``x -> z`` (absolute coordinates).
    rhs, plant : casadi.Function
        The simulation plant: ``plant`` is ``(x, u, d) -> x'`` at the table values, where ``d``
        are the known exogenous inputs of the scenario (rail velocity, meal glucose
        appearance, ...), unknown to the controller. When the case study is built with
        symbolic parameters (``nominal`` set: MAGLEV, glucose), ``rhs`` is ``(x, u, d, p) ->
        x'`` with ``p`` the values of ``params`` in order, so that
        ``simulate(case, ..., params={"m_c": 1200.0})`` runs the plant with other table
        values through the same compiled loop (the design model stays the nominal one);
        otherwise ``rhs`` is ``plant``.
    nominal : casadi.Function or None
        The plant at the table values when ``rhs`` is parametric (then ``plant``).
    x_op, u_op, w_op : ndarray
        Operating point (absolute coordinates); the design model is in deviations from it.
    linearization : Linearization
        The full result of the linearization (including the equilibrium residual).
    """

    name: str
    model: DisturbedModel
    params: Mapping[str, float]
    f: ca.Function
    g: ca.Function
    h: ca.Function
    w_op: np.ndarray
    linearization: Linearization
    description: str = ""
    nominal: ca.Function | None = None

    def _parametric(self) -> bool:
        return self.nominal is not None

    @property
    def plant(self) -> ca.Function:
        """The simulation plant ``(x, u, d) -> x'`` at the table values (``rhs`` itself when
        the case study has no symbolic parameters)."""
        return self.rhs if self.nominal is None else self.nominal


def build_case(
    name: str,
    params: Mapping[str, float],
    f: ca.Function,
    g: ca.Function,
    h: ca.Function,
    plant: ca.Function,
    x_op: np.ndarray,
    u_op: np.ndarray,
    *,
    delay: float = 0.0,
    description: str = "",
    tol: float = 1e-9,
    parametric: ca.Function | None = None,
) -> CaseStudy:
    """The case study of ``f`` linearized at (x_op, u_op); ``parametric`` (optional) the
    plant ``(x, u, d, p) -> x'`` with ``p`` the values of ``params`` in order (``plant`` is
    then its value at the table values)."""
    w_op = np.zeros(f.numel_in(2))
    lin = linearize(f, x_op, u_op, w_op, g=g, h=h, delay=delay, tol=tol)
    for a in (x_op, u_op, w_op):
        a.flags.writeable = False
    xop = ca.DM(x_op)
    return CaseStudy(
        rhs=plant if parametric is None else parametric,
        nominal=None if parametric is None else plant,
        x_op=x_op,
        u_op=u_op,
        measure=lambda x: g(x) - g(xop),
        output=lambda x: h(x) - h(xop),
        name=name,
        model=lin.model,
        params=freeze_params(params),
        f=f,
        g=g,
        h=h,
        w_op=w_op,
        linearization=lin,
        description=description,
    )


def comparison_gains(
    model: DisturbedModel, gamma: float, R: float, Theta: ArrayLike
) -> tuple[DOBC, np.ndarray, np.ndarray]:
    """The three laws compared in Secs. 3.5-3.6, all on one r = 2 ESO.

    Returns the r = 2 DOBC of Thm 3.3.1 and the gains, on the r = 2 ESO state, of the rejection
    design (3.24)/(3.29) (``[Kx, K~w, 0, 0]``) and of the r = 0 DOBC (``[Kx, K_w,0, 0, 0]``):
    the r = 0 and rejection laws give zero gain to the ESO's derivative estimates.
    """
    from ..feedback import dobc, rejection_gain

    d2 = dobc(model, gamma, R, r=2)
    d0 = dobc(model, gamma, R, r=0)
    pad = np.zeros((model.m, 2 * model.q))
    K_rej = np.hstack([d2.Kx, rejection_gain(model, d2.Kx, Theta), pad])
    K_r0 = np.hstack([d0.K, pad])
    return d2, K_rej, K_r0
