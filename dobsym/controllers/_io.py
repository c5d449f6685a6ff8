"""What a controller needs at the boundary of a real loop: a reference input, rate limits and an
operating point.

* **Reference input.** A tracking DOBC (``dobc(..., reference=True | Sr)``) carries the
  feedforward ``u = ... + sum_i Kr[i] rho^(i)`` (:mod:`dobsym._dobc_reference`). The step then
  takes a fourth argument ``ref``: either the stacked derivatives ``[rho; rho'; ...;
  rho^(r)]`` given by the caller (``reference="derivatives"``, (r+1) n_rho entries,
  derivative-major as ``DOBC.Kr_stacked``), or the samples rho_k alone (a
  :class:`~dobsym.ReferenceFilter` of order r, n_rho entries), whose state the controller
  carries after the observer's: ``eta = [observer state; filter state]``. The feedforward
  does not enter the loop (it drives it): ``sampled_loop()`` and the spectral radius are
  those of the controller without it.
* **Rate limits.** ``rate_limit`` (per input, in units of u per time unit of the model, e.g.
  V/s) bounds the change of the command per sample by ``rate_limit Ts``: with u_prev the input
  applied over the last period, ``u_k = clamp(clamp(u_raw, u_prev - rate Ts, u_prev + rate Ts),
  u_min, u_max)``. The magnitude limits always hold; the rate limit holds whenever u_prev is
  within them (always after the first step). The observer is fed the applied input u_prev, so
  the observer never winds up whatever limit is active (anti-windup of the ESO-based law: the
  disturbance estimate absorbs the saturation error of the previous period), and the reference
  path is a pure feedforward with no state of its own but the filter's, which is not fed back.
* **Operating point.** ``x_op``, ``u_op``, ``y_op`` (and ``ref_op``, the reference at the
  operating point) of the design model (a linearization): the CasADi ``step`` works in model
  coordinates (deviations, what :func:`dobsym.simulate` feeds it), and
  :meth:`SampledController.boundary_step` (the generated C and ``ctrl.runtime()``) in absolute
  units: ``y - y_op`` in, ``u + u_op`` out, ``u_prev - u_op`` fed back, ``ref - ref_op``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, as_vector, check_instance
from ..errors import ModelError, OptionError
from ..feedback import ReferenceFilter
from ..model import DisturbedModel

__all__ = ["OperatingPoint", "ReferenceInput", "RestState", "boundary_function",
           "check_rate_limit", "initial_reference", "limit_rate", "operating_point",
           "reference_input", "reference_samples", "rest_state"]


@dataclass(frozen=True, eq=False)
class ReferenceInput:
    """How a controller's step takes the reference (module docstring).

    ``kind`` is ``"derivatives"`` (the step's ``ref`` is ``[rho; ...; rho^(r)]``) or
    ``"samples"`` (``ref`` is rho_k, through ``filter``); ``Kr`` the stacked feedforward gain
    (m, (r+1) n_rho); ``size`` the width of ``ref``; ``state_size`` the filter's state.
    """

    kind: str
    channels: int
    order: int
    Kr: np.ndarray
    filter: ReferenceFilter | None

    @property
    def size(self) -> int:
        return self.channels if self.kind == "samples" else (self.order + 1) * self.channels

    @property
    def state_size(self) -> int:
        return 0 if self.filter is None else int(self.filter.A.shape[0])

    def stacked(self, zf: ca.SX, ref: ca.SX) -> ca.SX:
        """rho_r formed in the step from the filter state ``zf`` and the argument ``ref``."""
        f = self.filter
        if f is None:
            return ref
        return ca.mtimes(ca.DM(f.C), zf) + ca.mtimes(ca.DM(f.D), ref)

    def filter_next(self, zf: ca.SX, ref: ca.SX) -> ca.SX:
        f = self.filter
        if f is None:
            return zf
        return ca.mtimes(ca.DM(f.A), zf) + ca.mtimes(ca.DM(f.B), ref)

    def rest_state(self, rho: np.ndarray) -> np.ndarray:
        """The filter state at rest on the constant reference rho (n_rho,)."""
        f = self.filter
        if f is None:
            return np.zeros(0)
        xi = np.concatenate([rho, np.zeros(f.A.shape[0] - rho.size)])
        return xi - f.D @ rho

    def at_rest(self, rho: np.ndarray) -> np.ndarray:
        """The ``ref`` argument that holds rho constant: rho, or [rho; 0; ...; 0]."""
        return rho if self.kind == "samples" else np.concatenate(
            [rho, np.zeros(self.order * self.channels)])


def reference_input(design: object, reference: object, r: int, Ts: float | None
                    ) -> ReferenceInput | None:
    """The validated ``reference=`` of :func:`dobsym.controller` (None: no reference input; the
    feedforward of a tracking design is then unused, rho = 0)."""
    if reference is None:
        return None
    if Ts is None:
        raise ModelError("reference needs a sampled controller (Ts=...)")
    Kr = getattr(design, "Kr", ())
    Sr = getattr(design, "Sr", None)
    if not Kr or Sr is None:
        raise ModelError("reference needs a tracking design: dobsym.dobc(..., reference=True | "
                         "Sr) (its Kr feeds the reference forward)")
    nr = Sr.shape[1]
    Kr_s = np.hstack(Kr)
    if isinstance(reference, str):
        if reference != "derivatives":
            raise OptionError(f"reference must be 'derivatives' or a dobsym.ReferenceFilter; "
                              f"got {reference!r}")
        return ReferenceInput("derivatives", nr, r, Kr_s, None)
    filt = check_instance("reference", reference, ReferenceFilter,
                          what="'derivatives' or a dobsym.ReferenceFilter")
    if filt.order != r or filt.channels != nr:
        raise ModelError(f"reference: the filter (order {filt.order}, {filt.channels} "
                         f"channels) must have order r = {r} and n_rho = {nr} channels")
    if Ts is None or abs(filt.Ts - Ts) > 1e-12 * Ts:
        raise ModelError(f"reference: the filter's Ts = {filt.Ts:g} must be the controller's "
                         f"sample time ({Ts})")
    return ReferenceInput("samples", nr, r, Kr_s, filt)


def check_rate_limit(rate_limit: ArrayLike | None, m: int, Ts: float | None) -> np.ndarray | None:
    """``rate_limit`` as m positive numbers (a scalar broadcasts), or None."""
    if rate_limit is None:
        return None
    if Ts is None:
        raise ModelError("rate_limit needs a sampled controller (Ts=...)")
    v = np.array(as_array("rate_limit", rate_limit, what="vector"), dtype=float).reshape(-1)
    if v.size == 1:
        v = np.full(m, float(v[0]))
    if v.size != m or not np.all(v > 0) or not np.all(np.isfinite(v)):
        raise ModelError(f"rate_limit must be a positive number or {m} positive numbers (units "
                         f"of u per time unit); got {rate_limit!r:.60}")
    v.flags.writeable = False
    return v


def limit_rate(u_raw: ca.SX, u_prev: ca.SX, rate: np.ndarray | None, Ts: float | None) -> ca.SX:
    """u_raw within u_prev +- rate Ts (no change without a rate limit)."""
    if rate is None or Ts is None:
        return u_raw
    step = ca.DM(rate * Ts)
    return ca.fmin(ca.fmax(u_raw, u_prev - step), u_prev + step)


@dataclass(frozen=True, eq=False)
class OperatingPoint:
    """The operating point of the design model, absolute units (module docstring).

    ``ref_op`` has the width of the step's ``ref`` argument (the reference at the operating
    point, derivatives zero); empty without a reference input.
    """

    x_op: np.ndarray
    u_op: np.ndarray
    y_op: np.ndarray
    ref_op: np.ndarray

    @property
    def is_zero(self) -> bool:
        return not any(np.any(v != 0) for v in (self.u_op, self.y_op, self.ref_op))


def operating_point(model: DisturbedModel, ref: ReferenceInput | None, Sr: np.ndarray | None,
                    x_op: ArrayLike | None, u_op: ArrayLike | None, y_op: ArrayLike | None,
                    ref_op: ArrayLike | None) -> OperatingPoint:
    """Validated operating point; defaults: x_op = 0, u_op = 0, y_op = Cy x_op, ref_op the
    least-squares rho with Sr rho = Cz x_op."""
    n, m, p = model.n, model.m, model.p
    x = np.zeros(n) if x_op is None else as_vector("x_op", x_op, size=n)
    u = np.zeros(m) if u_op is None else as_vector("u_op", u_op, size=m)
    y = model.Cy @ x if y_op is None else as_vector("y_op", y_op, size=p)
    if ref is None:
        if ref_op is not None:
            raise ModelError("ref_op needs a reference input (controller(..., reference=))")
        rv = np.zeros(0)
    else:
        nr = ref.channels
        if ref_op is None:
            rho = np.zeros(nr) if Sr is None else np.linalg.lstsq(Sr, model.Cz @ x,
                                                                  rcond=None)[0]
        else:
            rho = as_vector("ref_op", ref_op, size=nr)
        rv = ref.at_rest(rho)
    for a in (x, u, y, rv):
        a.flags.writeable = False
    return OperatingPoint(x_op=x, u_op=u, y_op=y, ref_op=rv)


def boundary_function(step: ca.Function, op: OperatingPoint | None) -> ca.Function:
    """``step`` in absolute units at the boundary: ``(eta, y, u_prev[, ref])`` absolute,
    ``(eta_next, u)`` with u absolute; ``step`` itself when the operating point is zero."""
    if op is None or op.is_zero:
        return step
    names = [step.name_in(i) for i in range(step.n_in())]
    args = [ca.SX.sym(nm, step.size1_in(i)) for i, nm in enumerate(names)]
    dev = [args[0], args[1] - ca.DM(op.y_op), args[2] - ca.DM(op.u_op)]
    if len(args) == 4:
        dev.append(args[3] - ca.DM(op.ref_op))
    eta_next, u = step(*dev)
    return ca.Function(f"{step.name()}_abs", args, [eta_next, u + ca.DM(op.u_op)], names,
                       ["eta_next", "u"])


def rest_estimate(model: DisturbedModel, r: int, y: np.ndarray,
                  u: np.ndarray) -> tuple[np.ndarray, float]:
    """[x; w; 0; ...] of the design model at rest with measurement y and input u (deviations):
    the least-squares solution of ``A x + Bw w = -Bu u``, ``Cy x = y`` (w' = ... = 0), and the
    relative residual (0 when (y, u) is a steady state for some constant w)."""
    q, p = model.q, model.p
    M = np.block([[model.A, model.Bw], [model.Cy, np.zeros((p, q))]])
    b = np.concatenate([-model.Bu @ u, y])
    sol = np.linalg.lstsq(M, b, rcond=None)[0]
    res = float(np.linalg.norm(M @ sol - b)) / max(1.0, float(np.linalg.norm(b)))
    return np.concatenate([sol, np.zeros(r * q)]), res


@dataclass(frozen=True, eq=False)
class RestState:
    """A controller at rest at a measured steady state (:meth:`SampledController.rest_state`):
    the carried state ``eta``, the applied input ``u_prev`` and the reference ``ref`` that
    holds it (absolute units; ``ref`` empty without a reference input), and ``residual``, the
    relative residual of the steady-state equations (0 for an exact steady state)."""

    eta: np.ndarray
    u_prev: np.ndarray
    ref: np.ndarray
    residual: float


def rest_state(ctrl: object, y: ArrayLike, u: ArrayLike, ref: ArrayLike | None) -> RestState:
    """:meth:`SampledController.rest_state` (its docstring)."""
    model: DisturbedModel = ctrl.model  # type: ignore[attr-defined]
    op: OperatingPoint = ctrl.operating_point or operating_point(  # type: ignore[attr-defined]
        model, None, None, None, None, None, None)
    rin: ReferenceInput | None = ctrl.reference  # type: ignore[attr-defined]
    y_dev = as_vector("y", y, size=model.p) - op.y_op
    u_dev = as_vector("u", u, size=model.m) - op.u_op
    eta_hat, res = rest_estimate(model, ctrl.eso.r, y_dev, u_dev)  # type: ignore[attr-defined]
    if res > 1e-9:
        raise ModelError(f"y and u are not a steady state of the design model for any constant "
                         f"disturbance (relative residual {res:.3g}); give a measured rest")
    kw = {}
    ref_abs = np.zeros(0)
    if rin is not None:
        nr = rin.channels
        if ref is None:
            Sr = getattr(getattr(ctrl, "design", None), "Sr", None)
            Sr = np.eye(nr) if Sr is None else Sr
            rho = np.linalg.lstsq(Sr, model.Cz @ eta_hat[:model.n], rcond=None)[0]
        else:
            rho = as_vector("ref", ref, size=nr) - op.ref_op[:nr]
        kw["ref0"] = rho
        ref_abs = rin.at_rest(rho) + op.ref_op
    elif ref is not None:
        raise ModelError("ref needs a controller with a reference input")
    eta = ctrl.initial_state(eta_hat, u_prev=u_dev, y0=y_dev, **kw)  # type: ignore[attr-defined]
    return RestState(eta=eta, u_prev=u_dev + op.u_op, ref=ref_abs, residual=res)


def reference_samples(ctrl: object, reference: object, t: np.ndarray) -> np.ndarray | None:
    """The step's reference argument at the instants ``t`` (len(t), reference_size), model
    coordinates, from ``reference``: a function of t, a constant vector or samples (one row per
    instant); zeros when omitted; None for a controller without a reference input."""
    nr: int = ctrl.reference_size  # type: ignore[attr-defined]
    if nr == 0:
        if reference is not None:
            raise ModelError("reference needs a controller with a reference input "
                             "(controller(..., reference=...))")
        return None
    if reference is None:
        return np.zeros((t.size, nr))
    if callable(reference):
        return np.array([as_vector("reference(t)", np.atleast_1d(np.asarray(
            reference(float(tk)), dtype=float)), size=nr) for tk in t])
    arr = as_array("reference", reference)
    if arr.size == nr and arr.ndim <= 1:
        arr = np.tile(arr.reshape(-1), (t.size, 1))
    elif arr.ndim == 1 and nr == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2 or arr.shape[1] != nr or arr.shape[0] < t.size \
            or not np.all(np.isfinite(arr)):
        raise ModelError(f"reference must be a function of t, {nr} numbers or finite samples "
                         f"of shape ({t.size}, {nr}); got shape {arr.shape}")
    return np.ascontiguousarray(arr[: t.size], dtype=float)


def initial_reference(ctrl: object, rows: np.ndarray | None) -> dict[str, np.ndarray]:
    """``initial_state`` keywords that start a reference filter at rest on the first
    reference sample (none for other controllers)."""
    ref: ReferenceInput | None = getattr(ctrl, "reference", None)
    if ref is None or ref.filter is None or rows is None:
        return {}
    return {"ref0": rows[0, : ref.channels]}
