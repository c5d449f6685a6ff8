"""The controller as a stateful runtime object in absolute units, mirroring the generated C API:
``ctrl.runtime()`` -> :class:`ControllerRuntime`.

One step is ``u = runtime.step(y, ref)``: the carried state and the last applied input live in
the object, as in the C struct ``<name>_state``; ``set_applied_input`` is
``<name>_set_applied_input`` and ``reset`` is ``<name>_init`` (at the operating point, or at
rest at a measured steady state, :meth:`dobsym.SampledController.rest_state`).

The fast path: the step before its clamps is affine in ``[eta; y; u_prev; ref]`` (absolute
units: the operating point is the constant term), so it is read off once from
:meth:`~dobsym.SampledController.boundary_step` as one matrix ``M`` ((state + m) x (state + p +
m + n_ref + 1)), checked against the CasADi Function at random points, and a step is one
``numpy.dot`` into preallocated buffers plus the rate and magnitude clamps on plain floats.
It agrees with the CasADi step (and so with the generated C) to round-off, not bit for bit:
the sums are taken in another order.
"""

from __future__ import annotations

import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_vector
from ..errors import DesignError, ModelError
from ._base import SampledController, check_controller

__all__ = ["ControllerRuntime"]


def _count(n: int) -> str:
    return "1 finite number" if n == 1 else f"{n} finite numbers"


def _affine(ctrl: SampledController) -> np.ndarray:
    """[J_eta, J_y, J_u, J_ref, c] of (eta_next, u_raw) of the boundary step (absolute units)."""
    step = ctrl.boundary_step()
    law = ctrl.law
    if law is None:  # pragma: no cover - every sampled controller has a law
        raise ModelError("runtime needs the controller's law")
    sizes = ctrl.step_sizes()
    args = [ca.SX.sym(f"a{i}", s) for i, s in enumerate(sizes)]
    op = ctrl.operating_point
    dev = list(args)
    u_op = np.zeros(ctrl.eso.m) if op is None else op.u_op
    if op is not None and not op.is_zero:
        dev[1], dev[2] = args[1] - ca.DM(op.y_op), args[2] - ca.DM(op.u_op)
        if len(dev) == 4:
            dev[3] = args[3] - ca.DM(op.ref_op)
    eta_next = step(*args)[0]
    u_raw = law(*dev) + ca.DM(u_op)
    out = ca.vertcat(eta_next, u_raw)
    x = ca.vertcat(*args)
    J = ca.jacobian(out, x)
    if ca.depends_on(J, x):  # pragma: no cover - the sampled steps are linear before the clamp
        raise ModelError("runtime: the controller step is not affine before its limits")
    c = ca.substitute(out, x, ca.DM.zeros(x.shape[0]))
    M = np.hstack([np.array(ca.evalf(J), dtype=float), np.array(ca.evalf(c), dtype=float)])
    _check_affine(ctrl, M, ca.Function("affine_ref", args, [out]), sizes)
    return M


def _check_affine(ctrl: SampledController, M: np.ndarray, f: ca.Function,
                  sizes: tuple[int, ...]) -> None:
    """DesignError unless M reproduces the CasADi Function at random points (1e-12 relative)."""
    rng = np.random.default_rng(0)
    for _ in range(3):
        parts = [rng.standard_normal(s) for s in sizes]
        v = np.concatenate([*parts, [1.0]])
        ref = np.array(f(*parts), dtype=float).reshape(-1)
        got = M @ v
        if not np.allclose(got, ref, rtol=1e-12, atol=1e-12 * (1 + np.abs(ref).max())):
            raise DesignError("runtime: the prebuilt linear step disagrees with the CasADi "
                              f"step by {np.abs(got - ref).max():.3g}")


class ControllerRuntime:
    """A sampled controller as a stateful object in absolute units (module docstring).

    ``step(y, ref=None) -> u`` (absolute y (p), ref (the controller's ``reference_size``; None
    holds the last reference), returns u (m,) absolute, limits applied),
    ``set_applied_input(u)``, ``reset(at_rest=None, ref=None)``. ``eta`` and ``u_prev`` are
    the carried state (as in the C struct) and the input applied over the last period.

    Examples
    --------
    >>> import dobsym
    >>> G = dobsym.DisturbedModel([[-1.0]], [[1.0]], [[1.0]])
    >>> eso = dobsym.ESO(G, 0)
    >>> ctrl = dobsym.controller(dobsym.dobc(G, 1.0, 1.0, r=0), eso, eso.bandwidth(20.0),
    ...                          Ts=0.01, u_op=2.0, y_op=5.0, u_max=1.0)
    >>> rt = ctrl.runtime()
    >>> rt.reset(at_rest=([5.0], [2.0]))   # resting at the operating point
    >>> print(rt.step([5.0]))
    [2.0]
    """

    def __init__(self, controller: SampledController) -> None:
        ctrl = check_controller(controller, "runtime")
        self.controller = ctrl
        ns, p, m = ctrl.state_size, ctrl.eso.p, ctrl.eso.m
        nr = ctrl.reference_size
        self._ns, self._p, self._m, self._nr = ns, p, m, nr
        M = _affine(ctrl)  # columns [eta, y, u_prev, ref, 1]
        # reordered to the buffer layout [eta, u_prev, y, ref, 1], so that the product of
        # one buffer lands in the first ns + m entries of the other: [eta_next, u_raw]
        order = np.r_[0:ns, ns + p : ns + p + m, ns : ns + p, ns + p + m : M.shape[1]]
        self._M = np.ascontiguousarray(M[:, order])
        self._bufs = (np.zeros(M.shape[1]), np.zeros(M.shape[1]))
        for b in self._bufs:
            b[-1] = 1.0
        self._k = 0  # the buffer holding the current state
        op = ctrl.operating_point
        u_op = np.zeros(m) if op is None else op.u_op
        Ts = ctrl.Ts or 0.0
        inf = math.inf
        lo = [-inf] * m if ctrl.u_min is None else [float(a + b) for a, b in
                                                     zip(ctrl.u_min, u_op, strict=True)]
        hi = [inf] * m if ctrl.u_max is None else [float(a + b) for a, b in
                                                    zip(ctrl.u_max, u_op, strict=True)]
        rate = [inf] * m if ctrl.rate_limit is None else [float(v * Ts) for v in
                                                          ctrl.rate_limit]
        self._lim = tuple(zip(range(ns, ns + m), lo, hi, rate, strict=True))
        self._u_op = [float(v) for v in u_op]
        self._ref_op = np.zeros(nr) if op is None else np.array(op.ref_op)
        self.reset()

    # --- the state ---------------------------------------------------------------------------

    @property
    def eta(self) -> np.ndarray:
        """The carried state (a copy)."""
        return self._bufs[self._k][: self._ns].copy()

    @property
    def u_prev(self) -> np.ndarray:
        """The input applied over the last period, absolute (a copy)."""
        return self._bufs[self._k][self._ns : self._ns + self._m].copy()

    @property
    def ref(self) -> np.ndarray:
        """The reference held when ``step`` is given none (absolute)."""
        a = self._ns + self._m + self._p
        return self._bufs[self._k][a:-1].copy()

    def _set(self, eta: Any, u_prev: Any, ref: Any) -> None:
        ns, m, a = self._ns, self._m, self._ns + self._m + self._p
        for v in self._bufs:
            v[:ns], v[ns : ns + m], v[a:-1] = eta, u_prev, ref

    def reset(self, at_rest: tuple[ArrayLike, ArrayLike] | None = None, *,
              ref: ArrayLike | None = None) -> None:
        """Restart: at the operating point (``eta`` zero, u_prev = u_op, the reference at
        ``ref_op``; ``<name>_init(s, NULL, NULL)``), or ``at_rest=(y, u)``: at rest at the
        measured steady state y under u (absolute units), the reference held at ``ref`` or the
        tracked output at rest (:meth:`dobsym.SampledController.rest_state`).

        Parameters
        ----------
        at_rest : (array_like (p,), array_like (m,)), optional
            The measured steady state ``(y, u)``, absolute units; default: restart at the
            operating point.
        ref : array_like (n_rho,), optional
            With ``at_rest``: the reference held at rest (absolute units; default the tracked
            output at rest). Refused (ModelError) without ``at_rest``.
        """
        if at_rest is None:
            if ref is not None:
                raise ModelError("ref is given with at_rest (the reference at rest)")
            self._set(0.0, self._u_op, self._ref_op)
            return
        if not isinstance(at_rest, tuple) or len(at_rest) != 2:
            raise ModelError(f"at_rest must be a pair (y, u) of the measured steady state; got "
                             f"{at_rest!r:.60}")
        rs = self.controller.rest_state(at_rest[0], at_rest[1], ref=ref)
        self._set(rs.eta, rs.u_prev, rs.ref)

    def set_applied_input(self, u: ArrayLike) -> None:
        """Tell the observer the input actually applied (absolute units) before the next step
        (``<name>_set_applied_input``).

        Parameters
        ----------
        u : array_like (m,)
            The input applied over the current period, absolute units (e.g. after a
            saturation outside the controller).
        """
        v = self._bufs[self._k]
        v[self._ns : self._ns + self._m] = as_vector("u", u, size=self._m)

    # --- the step ----------------------------------------------------------------------------

    def step(self, y: Any, ref: Any = None) -> list[float]:
        """One sample: absolute measurement ``y`` (p numbers) and reference ``ref`` (None: the
        last one) in, the absolute input u_k (a list of m floats, limits applied) out; the
        state advances. A scalar ``y`` or ``ref`` stands for one number. ModelError for a y
        or ref of the wrong size or not finite (the state is then unchanged, as the C step
        keeps its state).

        Parameters
        ----------
        y : float or sequence of float (p,)
            The measurement y_k, absolute units.
        ref : float or sequence of float (reference_size,), optional
            The step's reference argument, absolute units (None: the last one, initially
            ``ref_op`` or the reference at rest).

        Returns
        -------
        list of float (m,)
            The input u_k, absolute units, rate and magnitude limits applied.
        """
        if not hasattr(y, "__len__"):  # a scalar: one measured output
            y = (y,)
        if ref is not None and not hasattr(ref, "__len__"):  # one reference channel
            ref = (ref,)
        try:
            if len(y) != self._p or not all(map(math.isfinite, y)):
                raise ValueError
            if ref is not None and (len(ref) != self._nr or not all(map(math.isfinite, ref))):
                raise ValueError
        except (TypeError, ValueError):
            raise self._bad(y, ref) from None
        k = self._k
        v, w = self._bufs[k], self._bufs[1 - k]
        a = self._ns + self._m
        v[a : a + self._p] = y
        b = a + self._p
        if ref is not None:
            v[b:-1] = ref
        np.dot(self._M, v, out=w[:a])
        w[b:-1] = v[b:-1]
        u = []
        for i, lo, hi, d in self._lim:
            prev = v[i]
            ui = min(max(min(max(w[i], prev - d), prev + d), lo), hi)
            w[i] = ui
            u.append(float(ui))
        self._k = 1 - k
        return u

    def _bad(self, y: Any, ref: Any) -> ModelError:
        try:
            yv = np.asarray(y, dtype=float).reshape(-1)
            ok = yv.size == self._p and bool(np.all(np.isfinite(yv)))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            return ModelError(f"y must be {_count(self._p)} (absolute units); got "
                              f"{y!r:.60}")
        if self._nr == 0:
            return ModelError("ref must be None: the controller has no reference input")
        return ModelError(f"ref must be {_count(self._nr)} (absolute units); got "
                          f"{ref!r:.60}")
