"""python-control interop of the controller layer: a dobsym controller as a python-control system.

A sampled controller's ``step`` ``(eta, y_k, u_{k-1}) -> (eta_next, u_k)`` (3.17) becomes a
discrete-time system with sample time ``dt = Ts``, input y (``y[i]``), output u (``u[i]``) and
state ``[eta; u_prev]``: the input the controller issued at the previous sample, which it feeds
back to its observer, is internal, as in :func:`dobsym.simulate`.

* :func:`controller_statespace` is the linear (unsaturated) realisation, a ``control.StateSpace``
  read off the exact linear maps of ``step`` and ``law``; for a continuous-time controller
  (``Ts=None``) the continuous ESO (3.17a) with the law u = K eta_hat (3.17b);
* :func:`controller_iosystem` is the controller itself, limits included: a
  ``control.NonlinearIOSystem`` whose update and output evaluate ``ctrl.step``.

python-control does not interconnect a continuous plant with a discrete controller (every
system of ``control.interconnect`` shares one timebase). Sample the plant with a zero-order hold,
``control.sample_system(plant, Ts, method="zoh")``, which is exactly what :func:`dobsym.simulate`
does to the input between samples; the interconnection then reproduces dobsym's sampled loop
(``tests/test_interop.py`` checks it to 1e-9 on the DC motor and the linearized MAGLEV).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..model import python_control
from ._base import SampledController, check_controller
from ._controller import Controller

__all__ = ["controller_iosystem", "controller_statespace"]


def _labels(ctrl: SampledController, *, sampled: bool) -> dict[str, list[str]]:
    p, m = ctrl.eso.p, ctrl.eso.m
    states = [f"eta[{i}]" for i in range(ctrl.state_size if sampled else ctrl.eso.l)]
    if sampled:
        states += [f"u_prev[{i}]" for i in range(m)]
    inputs = [f"y[{i}]" for i in range(p)]
    if sampled:  # a reference input follows y ("y [and reference] in")
        inputs += [f"ref[{i}]" for i in range(ctrl.reference_size)]
    return {"inputs": inputs, "outputs": [f"u[{i}]" for i in range(m)], "states": states}


def _jacobians(f: ca.Function, sizes: tuple[int, ...], out: int) -> list[np.ndarray]:
    """d f_out / d arg for every argument of ``f``, checked constant (f_out is affine)."""
    args = [ca.SX.sym(f"a{i}", s) for i, s in enumerate(sizes)]
    o = f.call(args)[out]
    blocks = [ca.jacobian(o, a) for a in args]
    if any(ca.depends_on(J, ca.vertcat(*args)) for J in blocks):  # pragma: no cover
        raise ModelError(f"the controller's {f.name()} is not linear in (eta, y, u_prev)")
    return [np.array(ca.evalf(J), dtype=float) for J in blocks]


def _sampled(ctrl: SampledController, what: str, continuous: bool) -> tuple[ca.Function, float]:
    if continuous:
        raise ModelError(f"{what}: continuous=True needs a continuous-time controller "
                         f"(Ts=None); this one is sampled at Ts = {ctrl.Ts:g}: use "
                         "continuous=False (the discrete realisation, dt = Ts)")
    if ctrl.Ts is None:
        raise ModelError(f"{what}: the controller is continuous-time (Ts=None): pass "
                         "continuous=True, or build it with dobsym.controller(..., Ts=...)")
    step, _, Ts = ctrl.sampled_parts(what)
    return step, Ts


def controller_statespace(ctrl: SampledController, *, continuous: bool = False,
                          name: str | None = None) -> Any:
    """The controller's linear realisation (limits inactive) as a python-control StateSpace.

    Sampled (``continuous=False``): with ``eta_next = Fe eta + Fy y + Fu u_prev`` (from
    ``step``) and ``u = Ge eta + Gy y + Gu u_prev`` (``law``, before the clamp), the state
    ``xc = [eta; u_prev]`` evolves as::

        xc_{k+1} = [[Fe, Fu], [Ge, Gu]] xc_k + [[Fy], [Gy]] y_k
        u_k      = [Ge, Gu] xc_k + Gy y_k

    with ``dt = Ts``: the input issued at the previous sample, fed back to the observer, is the
    internal state ``u_prev`` (3.17). The initial state that :func:`dobsym.simulate` starts from
    is ``[ctrl.initial_state(eta_hat0, u_prev=u_prev, y0=y0); u_prev]``.

    Continuous (``continuous=True``, a controller built with ``Ts=None``): the ESO (3.17a)
    ``eta_hat' = rhs(eta_hat, y, u)`` with the law u = K eta_hat (3.17b), a continuous
    StateSpace on eta_hat.

    Parameters
    ----------
    ctrl : SampledController
        :func:`dobsym.controller` or :func:`dobsym.predictor_controller` (sampled), or a
        continuous :func:`dobsym.controller`.
    continuous : bool
        The continuous realisation of a continuous-time controller (see above).
    name : str, optional
        The system's name.

    Returns
    -------
    control.StateSpace
        Inputs ``y[i]`` (then ``ref[i]`` for a controller with a reference input: the
        feedforward's columns of B and D), outputs ``u[i]``, states ``eta[i]`` (and
        ``u_prev[i]``).

    Raises
    ------
    ArgumentTypeError
        ``ctrl`` not a dobsym controller.
    ModelError
        ``continuous`` that does not match the controller's time domain.
    DobsymError
        python-control is not installed.

    Examples
    --------
    >>> import dobsym
    >>> G = dobsym.DisturbedModel([[1.0]], [[1.0]], [[1.0]])
    >>> eso = dobsym.ESO(G, 0)
    >>> ctrl = dobsym.controller(dobsym.dobc(G, 1.0, 1.0, r=0), eso, eso.bandwidth(20.0),
    ...                          Ts=0.01)
    >>> K = dobsym.controller_statespace(ctrl)
    >>> K.dt, K.input_labels, K.output_labels, K.state_labels
    (0.01, ['y[0]'], ['u[0]'], ['eta[0]', 'eta[1]', 'u_prev[0]'])

    See Also
    --------
    controller_iosystem : The controller with its limits, as a nonlinear system.
    to_statespace : The design model as a python-control StateSpace.
    controller : The controller that is realised.
    """
    ct = python_control()
    ctrl = check_controller(ctrl, "controller_statespace", sampled=False)
    kw: dict[str, Any] = {} if name is None else {"name": name}
    if continuous and ctrl.Ts is None and isinstance(ctrl, Controller):
        l, p, m = ctrl.eso.l, ctrl.eso.p, ctrl.eso.m
        Je, Jy, Ju = _jacobians(ctrl.rhs, (l, p, m), 0)
        K = np.asarray(ctrl.K, dtype=float)
        return ct.ss(Je + Ju @ K, Jy, K, np.zeros((m, p)),
                     **_labels(ctrl, sampled=False), **kw)
    step, Ts = _sampled(ctrl, "controller_statespace", continuous)
    law = ctrl.law
    if law is None:  # pragma: no cover - every sampled controller has a law
        raise ModelError("controller_statespace needs the controller's law")
    sizes = ctrl.step_sizes()
    Fe, Fy, Fu, *Fr = _jacobians(step, sizes, 0)
    Ge, Gy, Gu, *Gr = _jacobians(law, sizes, 0)
    A = np.block([[Fe, Fu], [Ge, Gu]])
    if Fr:  # the reference input: B and D gain its columns
        Fy, Gy = np.hstack([Fy, Fr[0]]), np.hstack([Gy, Gr[0]])
    return ct.ss(A, np.vstack([Fy, Gy]), np.hstack([Ge, Gu]), Gy, dt=Ts,
                 **_labels(ctrl, sampled=True), **kw)


def controller_iosystem(ctrl: SampledController, *, name: str | None = None) -> Any:
    """The controller, limits included, as a python-control NonlinearIOSystem.

    Sampled controller: a discrete-time system (``dt = Ts``) on ``xc = [eta; u_prev]`` whose
    update and output evaluate ``ctrl.step`` (3.17), ``(eta_next, u_k) = step(eta, y_k,
    u_prev)``, ``xc_{k+1} = [eta_next; u_k]``, output u_k: the clamp to ``u_min``/``u_max``
    and the feedback of the clamped input to the observer are exactly dobsym's. Interconnected
    (``control.interconnect``) with the plant sampled by a zero-order hold
    (``control.sample_system(plant, Ts, method="zoh")``; python-control does not mix
    timebases) it reproduces :func:`dobsym.simulate` when started from
    ``[ctrl.initial_state(eta_hat0, u_prev=u_prev, y0=y0); u_prev]`` (simulate's defaults:
    ``eta_hat0 = 0``, ``u_prev = 0``, ``y0`` the first measurement).

    Continuous controller (``Ts=None``): a continuous system on eta_hat,
    ``eta_hat' = rhs(eta_hat, y, u)``, ``u = clamp(K eta_hat)`` (``ctrl.rhs``, ``ctrl.output``).

    Parameters
    ----------
    ctrl : SampledController
        :func:`dobsym.controller` or :func:`dobsym.predictor_controller`.
    name : str, optional
        The system's name.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs ``y[i]`` (then ``ref[i]`` with a reference input), outputs ``u[i]``, states
        ``eta[i]`` (and ``u_prev[i]``). The output
        depends on the input y_k (the estimate uses the current sample): interconnect it with
        a plant without feedthrough from u to y.

    Raises
    ------
    ArgumentTypeError
        ``ctrl`` not a dobsym controller.
    DobsymError
        python-control is not installed.

    Examples
    --------
    >>> import dobsym
    >>> G = dobsym.DisturbedModel([[1.0]], [[1.0]], [[1.0]])
    >>> eso = dobsym.ESO(G, 0)
    >>> ctrl = dobsym.controller(dobsym.dobc(G, 1.0, 1.0, r=0), eso, eso.bandwidth(20.0),
    ...                          Ts=0.01, u_min=-1.0, u_max=1.0)
    >>> sys = dobsym.controller_iosystem(ctrl)
    >>> sys.dt, sys.nstates
    (0.01, 3)
    >>> [float(sys.output(0.0, [x, 0.0, 0.0], [0.0])[0]) for x in (0.1, 2.0)]  # u_min = -1
    [-0.24142135623730..., -1.0]

    See Also
    --------
    controller_statespace : The linear realisation, limits inactive.
    plant_from_nlsys : A python-control system as a dobsym plant.
    simulate : dobsym's own closed loop, which the interconnection reproduces.
    """
    ct = python_control()
    ctrl = check_controller(ctrl, "controller_iosystem", sampled=False)
    kw: dict[str, Any] = {} if name is None else {"name": name}
    if ctrl.Ts is None and isinstance(ctrl, Controller):
        rhs, out = ctrl.rhs, ctrl.output

        def flow(t: float, x: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
            return np.array(rhs(x, y, out(x)), dtype=float).reshape(-1)

        def law(t: float, x: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
            return np.array(out(x), dtype=float).reshape(-1)

        return ct.nlsys(flow, law, dt=0, **_labels(ctrl, sampled=False), **kw)
    step, Ts = _sampled(ctrl, "controller_iosystem", False)
    ns, p = ctrl.state_size, ctrl.eso.p
    split = ctrl.reference_size > 0

    def args(x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        v = np.asarray(v, dtype=float).reshape(-1)
        return (x[:ns], v[:p], x[ns:], v[p:]) if split else (x[:ns], v, x[ns:])

    def update(t: float, x: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
        eta_next, u = step(*args(x, y))
        return np.concatenate([np.array(eta_next, dtype=float).reshape(-1),
                               np.array(u, dtype=float).reshape(-1)])

    def output(t: float, x: np.ndarray, y: np.ndarray, params: Any) -> np.ndarray:
        return np.array(step(*args(x, y))[1], dtype=float).reshape(-1)

    return ct.nlsys(update, output, dt=Ts, **_labels(ctrl, sampled=True), **kw)
