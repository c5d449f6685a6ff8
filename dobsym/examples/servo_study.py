"""The DC motor position servo: ``dobsym reproduce servo``.

The plant is the DC motor of the shipped model file ``dc_motor.toml`` (``dobsym.model_files``;
not in the thesis: J = 0.01 kg m^2, b = 0.1 N m s, K = 0.01 N m/A, R = 1 Ohm, L = 0.5 H;
x = [angle, speed, current], u = armature voltage, y = [angle, current], z = angle) with a
small Coulomb friction added, ``T_f = FRICTION * tanh(speed / FRICTION_SPEED)`` on the shaft
(a smooth sign, 2 mN m, 10 % of the load step): a plant that neither the thesis nor the design
model contains. Sampled at 1 kHz, every controller sees the same limits, realistic for a small
motor on a 12 V H-bridge: ``|u| <= 12 V`` and a slew rate of ``200 V/s`` (0 to 12 V in 60 ms;
it caps the current transients di/dt = 2 u' A/s of the 0.5 H winding).

Scenarios (10 s, a load torque of 20 mN m stepping in at 6 s, during the hold): a 1 rad angle
step at 0.5 s, and a trapezoid from 0 to 1 rad between 0.5 s and 2.5 s (0.5 rad/s, 5 V of
back-emf and friction at the motor's 0.1 rad/s per volt).

Controllers:

* ``dobc_r0`` and ``dobc_r1``: the sampled-data DOBC (2.9) with reference feedforward
  (``dobc(..., r=r, Ts=, reference=True)``: z = angle - rho) and the model file's weights
  (gamma = 1e-3, R = 1), the discrete ESO of order l = 3 + 2 (r + 1) with the model file's
  s-plane poles mapped by exp(lambda Ts) (current form), the reference through
  ``dobsym.reference_filter(r, 20 rad/s)``; run by :func:`dobsym.simulate`.
* ``pid``: SIMC (Skogestad 2003, Table 1, "integrating process with lag") on the model reduced
  by the half rule to k' e^(-theta s) / (s (tau2 s + 1)): the exact u -> angle transfer is
  2 / (s (s^2 + 12 s + 20.02)), so k' = 2 / 20.02, tau2 = 1/p1 + (1/p2) / 2 (p1, p2 the
  mechanical/electrical poles), theta = (1/p2) / 2 + Ts / 2 (the hold's half sample); the
  series PID Kc = 1 / (k' (tau_c + theta)), tau_I = 4 (tau_c + theta), tau_D = tau2 with the
  "tight" choice tau_c = theta, turned into the parallel form. Discretized as in Astrom and
  Hagglund (PID Controllers, 1995, Sec. 3.6): derivative on the measurement filtered with
  Td / N (N = 10, backward difference), back-calculation anti-windup with Tt = sqrt(Ti Td).
* ``adrc``: linear ADRC (Gao 2003 bandwidth parametrization) on the chain of integrators
  angle''' = b0 u + f with b0 = K / (J L) = 2 (the motor's relative degree is 3): the ESO of
  that chain (``dobsym.ESO`` of the chain model with r = 0, ``ESO.bandwidth(omega_o)``: all
  four poles at -omega_o) discretized by ZOH (predictor form, one sample of latency,
  omega_o Ts = 0.05), the state feedback (s + omega_c)^3 on the estimate with the total
  disturbance cancelled; fed the applied input (its anti-windup). omega_o = 50 rad/s puts the
  ESO among the DOBC's ESO poles (40-80 rad/s), so both observers are about as fast and as
  noise-sensitive; omega_c = omega_o / 5 = 10 rad/s, the motor's mechanical pole (the chain
  model leaves the poles at 10 and 2 rad/s to the ESO as part of f; a slower omega_c with
  omega_o = 5 omega_c estimates f too slowly: at omega_c = 4 the load peak is 23 mrad).

PID and LADRC take the raw reference sample (the PID's derivative acts on the measurement, so a
step gives no derivative kick); the DOBCs take it through their filter, as ``reference=``
requires. PID and LADRC are not dobsym controllers, so :func:`dobsym.simulate` cannot run
them: they run in :func:`run_loop`, this module's own loop with simulate's plant
discretization (RK4, 2 steps per period - what ``integrator='auto'`` chooses here - the input
held over the period, the limited input computed from y_k at t_k). ``tests/test_servo.py``
checks that this loop reproduces :func:`dobsym.simulate` on a DOBC controller (9e-11 V,
2e-13 rad over 4 s with the limits active).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from ._base import progress_or_silent

__all__ = ["ADRC", "CONTROLLERS", "FRICTION", "LOAD", "PID_N", "RATE_LIMIT", "SCENARIOS",
           "TS", "U_MAX", "adrc_design", "adrc_step", "c_package", "c_replay", "dobc_controller",
           "figures", "gamma_sweep", "load_torque", "markdown", "metrics", "motor_spec", "pid_step",
           "pid_tuning", "reference", "reproduce", "run_loop", "servo_plant", "study"]

TS = 1e-3  #: sample time (s)
U_MAX = 12.0  #: |u| limit (V)
RATE_LIMIT = 200.0  #: |du/dt| limit (V/s)
FRICTION, FRICTION_SPEED = 2e-3, 1e-2  #: Coulomb friction (N m) and its tanh speed (rad/s)
LOAD, T_LOAD = 2e-2, 6.0  #: load torque step (N m) and when it steps in (s)
T_FINAL = 10.0  #: run length (s)
ANGLE, T_REF, RAMP = 1.0, 0.5, 2.0  #: setpoint (rad), when it starts (s), trapezoid ramp (s)
SCENARIOS = ("step", "trapezoid")
CONTROLLERS = ("dobc_r0", "dobc_r1", "pid", "adrc")
PID_N = 10.0  #: derivative filter Td / N
ADRC: Mapping[str, float] = {"omega_c": 10.0, "omega_o": 50.0, "b0": 2.0}
SUBSTEPS = 2  #: RK4 steps per period (simulate's automatic choice for this plant)
FILTER_BANDWIDTH = 20.0  #: the DOBC's reference filter (rad/s)
SETTLE_BAND, LOAD_BAND = 0.02, 2e-3  #: settling bands: 2 % of the step, 2 mrad after the load


def motor_spec(name: str = "dc_motor") -> Any:
    """A shipped model file (``dobsym.model_files``: ``dc_motor.toml``, or
    ``dc_motor_servo.toml``, its tracking version with this study's limits), read.

    Examples
    --------
    >>> spec = motor_spec()
    >>> spec.name, spec.Ts, spec.r
    ('dc_motor', 0.001, 1)
    """
    from ..job import load_design_file

    try:
        with resources.as_file(resources.files("dobsym.model_files") / f"{name}.toml") as p:
            return load_design_file(p)
    except ModuleNotFoundError:  # a checkout not (re)installed: the source tree's codegen/
        return load_design_file(Path(__file__).resolve().parents[2] / "codegen" / f"{name}.toml")


def servo_plant(model: Any = None, *, friction: float = FRICTION) -> Any:
    """The simulated motor: the model file's dynamics plus the Coulomb friction
    ``friction * tanh(speed / FRICTION_SPEED)`` on the shaft, ``(x, u, d) -> x'`` with d the
    model's w = [load torque, supply voltage disturbance]."""
    from ..model import NonlinearPlant

    model = motor_spec().model if model is None else model
    x, u, d = ca.SX.sym("x", 3), ca.SX.sym("u", 1), ca.SX.sym("d", 2)
    torque = ca.vertcat(d[0] + friction * ca.tanh(x[1] / FRICTION_SPEED), d[1])
    rhs = ca.mtimes(ca.DM(model.A), x) + ca.mtimes(ca.DM(model.Bu), u) \
        + ca.mtimes(ca.DM(model.Bw), torque)
    return NonlinearPlant(ca.Function("servo", [x, u, d], [rhs]))


def load_torque(load: float = LOAD) -> ca.Function:
    """The exogenous input ``t -> [load torque, 0]``: ``load`` from :data:`T_LOAD` on."""
    t = ca.SX.sym("t")
    return ca.Function("load", [t], [ca.vertcat(ca.if_else(t >= T_LOAD, load, 0.0), 0.0)])


def reference(name: str, t: Any) -> np.ndarray:
    """The angle reference ``name`` ("step" or "trapezoid") and its slope at times ``t``:
    an array (len(t), 2) of [rho, rho'].

    Examples
    --------
    >>> reference("trapezoid", [0.0, 1.5, 5.0]).round(3).tolist()
    [[0.0, 0.0], [0.5, 0.5], [1.0, 0.0]]
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if name == "step":
        return np.column_stack([np.where(t >= T_REF, ANGLE, 0.0), np.zeros_like(t)])
    if name == "trapezoid":
        s = np.clip((t - T_REF) / RAMP, 0.0, 1.0)
        slope = np.where((t >= T_REF) & (t < T_REF + RAMP), ANGLE / RAMP, 0.0)
        return np.column_stack([ANGLE * s, slope])
    from ..errors import OptionError

    raise OptionError(f"reference name must be one of {SCENARIOS}, got {name!r}")


def dobc_controller(r: int, spec: Any = None, *, ref: Any = "filter") -> Any:
    """The tracking DOBC of order ``r`` (module docstring) with the study's limits;
    ``ref="derivatives"`` takes [rho, ..., rho^(r)] instead of samples through the filter."""
    from ..controllers import controller
    from ..feedback import dobc, reference_filter
    from ..observer import ESO

    spec = motor_spec() if spec is None else spec
    model = spec.model
    design = dobc(model, spec.gamma, spec.R, r=r, Ts=TS, reference=True)
    eso = ESO(model, r)
    gain = eso.place(spec.observer["poles"][:eso.l], Ts=TS, form="current")
    rf = reference_filter(r, FILTER_BANDWIDTH, TS) if ref == "filter" else ref
    return controller(design, eso, gain, reference=rf, rate_limit=RATE_LIMIT, u_min=-U_MAX,
                      u_max=U_MAX)


def pid_tuning(model: Any = None, *, tau_c: float | None = None) -> dict[str, float]:
    """SIMC PID for the motor (module docstring), computed from ``model``.

    Returns the reduced model (k', tau2, theta), tau_c, the series (Kc, tau_I, tau_D) and
    parallel (K, Ti, Td) settings, N and the anti-windup time Tt, all in s, V and rad.
    """
    model = motor_spec().model if model is None else model
    A = np.asarray(model.A, dtype=float)
    b = np.asarray(model.Bu, dtype=float)[:, 0]
    p = np.sort(-np.linalg.eigvals(A[1:, 1:]).real)  # mechanical/electrical poles, > 0
    k = float((A[0, 1] * A[1, 2] * b[2]) / np.prod(p))  # 2 / 20.02: angle'' gain at DC
    slow, fast = 1.0 / p[0], 1.0 / p[1]
    tau2, theta = slow + fast / 2, fast / 2 + TS / 2  # half rule, plus the hold
    tc = theta if tau_c is None else float(tau_c)
    Kc, tI, tD = 1.0 / (k * (tc + theta)), 4.0 * (tc + theta), tau2
    K, Ti, Td = Kc * (1 + tD / tI), tI + tD, tI * tD / (tI + tD)
    vals = {"k": k, "tau2": tau2, "theta": theta, "tau_c": tc, "Kc": Kc, "tau_I": tI,
            "tau_D": tD, "K": K, "Ti": Ti, "Td": Td, "N": PID_N, "Tt": math.sqrt(Ti * Td)}
    return {n: float(v) for n, v in vals.items()}


def _limit(v: Any, u_prev: Any) -> Any:
    """Rate limit around u_prev, then the magnitude limit (the order of dobsym's step)."""
    du = RATE_LIMIT * TS
    u = ca.fmin(ca.fmax(v, u_prev - du), u_prev + du)
    return ca.fmin(ca.fmax(u, -U_MAX), U_MAX)


def pid_step(tuning: Mapping[str, float]) -> ca.Function:
    """The sampled PID ``(c, y, u_prev, ref) -> (c_next, u)``, c = [I, D, angle_{k-1}].

    Examples
    --------
    >>> f = pid_step(pid_tuning())
    >>> c, u = f([0, 0, 0], [0.0, 0.0], 0.0, [1.0, 0.0])
    >>> round(float(u), 3)  # the rate limit: 200 V/s for 1 ms
    0.2
    """
    K, Ti, Td, N, Tt = (tuning[k] for k in ("K", "Ti", "Td", "N", "Tt"))
    c, y, up, ref = (ca.SX.sym(n, s) for n, s in (("c", 3), ("y", 2), ("u_prev", 1),
                                                   ("ref", 2)))
    ad, bd = Td / (Td + N * TS), K * Td * N / (Td + N * TS)
    D = ad * c[1] - bd * (y[0] - c[2])
    v = K * (ref[0] - y[0]) + c[0] + D
    u = _limit(v, up)
    I_next = c[0] + K * TS / Ti * (ref[0] - y[0]) + TS / Tt * (u - v)
    return ca.Function("pid", [c, y, up, ref], [ca.vertcat(I_next, D, y[0]), u],
                       ["c", "y", "u_prev", "ref"], ["c_next", "u"])


def adrc_design(omega_c: float = ADRC["omega_c"], omega_o: float = ADRC["omega_o"],
                b0: float = ADRC["b0"]) -> dict[str, Any]:
    """Linear ADRC of the third-order chain (module docstring): the ESO gain L of
    ``ESO.bandwidth(omega_o)``, its ZOH discretization (Phi, Gamma on [u; angle]) and the
    feedback gains [omega_c^3, 3 omega_c^2, 3 omega_c]."""
    from ..model import DisturbedModel
    from ..observer import ESO

    chain = DisturbedModel(A=np.eye(3, k=1), Bu=[[0.0], [0.0], [b0]],
                                  Bw=[[0.0], [0.0], [1.0]], Cy=[[1.0, 0.0, 0.0]],
                                  Cz=[[1.0, 0.0, 0.0]])
    eso = ESO(chain, 0)
    L = np.asarray(eso.bandwidth(omega_o).L, dtype=float)
    Ab = np.asarray(eso.A, dtype=float)
    Bb = np.asarray(eso.Bu, dtype=float)
    Cb = np.asarray(eso.C, dtype=float)
    F, G = Ab - L @ Cb, np.hstack([Bb, L])
    big = np.zeros((6, 6))
    big[:4, :4], big[:4, 4:] = F * TS, G * TS
    E = scipy.linalg.expm(big)
    return {"omega_c": omega_c, "omega_o": omega_o, "b0": b0, "L": L, "Phi": E[:4, :4],
            "Gamma": E[:4, 4:], "gains": [omega_c ** 3, 3 * omega_c ** 2, 3 * omega_c]}


def adrc_step(design: Mapping[str, Any]) -> ca.Function:
    """The sampled ADRC ``(c, y, u_prev, ref) -> (c_next, u)``, c the ESO estimate
    [angle, angle', angle'', f] (one sample old)."""
    c, y, up, ref = (ca.SX.sym(n, s) for n, s in (("c", 4), ("y", 2), ("u_prev", 1),
                                                   ("ref", 2)))
    k0, k1, k2 = design["gains"]
    v = (k0 * (ref[0] - c[0]) - k1 * c[1] - k2 * c[2] - c[3]) / design["b0"]
    u = _limit(v, up)
    Phi, Gam = ca.DM(design["Phi"]), ca.DM(design["Gamma"])
    c_next = ca.mtimes(Phi, c) + ca.mtimes(Gam, ca.vertcat(u, y[0]))
    return ca.Function("adrc", [c, y, up, ref], [c_next, u], ["c", "y", "u_prev", "ref"],
                       ["c_next", "u"])


def run_loop(plant: Any, step: ca.Function, c0: Any, ref: np.ndarray, *,
             t_final: float = T_FINAL, exogenous: ca.Function | None = None,
             substeps: int = SUBSTEPS) -> dict[str, np.ndarray]:
    """The sampled loop of ``step`` ``(c, y, u_prev, ref_k) -> (c_next, u)`` on ``plant``
    (a NonlinearPlant in model coordinates, y = Cy x of the motor): at t_k = k Ts, y_k from
    x(t_k), u_k = step(...), u_k held over [t_k, t_k + Ts) by ``substeps`` RK4 steps (the
    exogenous input at the stage times, as :func:`dobsym.simulate`). ``ref`` has one row per
    step. Returns t, angle, u (the applied input) and x."""
    exo = load_torque() if exogenous is None else exogenous
    nc, nr = step.numel_in(0), step.numel_in(3)
    Cy = ca.DM([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    s, tk, rk = ca.SX.sym("s", 3 + nc + 1), ca.SX.sym("t"), ca.SX.sym("r", nr)
    x, c, up = s[:3], s[3:3 + nc], s[3 + nc:]
    c_next, u = step(c, ca.mtimes(Cy, x), up, rk)
    h = TS / substeps
    f = plant.rhs
    for i in range(substeps):
        ti = tk + i * h
        k1 = f(x, u, exo(ti))
        k2 = f(x + 0.5 * h * k1, u, exo(ti + 0.5 * h))
        k3 = f(x + 0.5 * h * k2, u, exo(ti + 0.5 * h))
        k4 = f(x + h * k3, u, exo(ti + h))
        x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    one = ca.Function("one", [s, ca.vertcat(tk, rk)], [ca.vertcat(x, c_next, u),
                                                        ca.vertcat(s[:3], u)])
    n = int(round(t_final / TS))
    t = np.arange(n) * TS
    ref = np.asarray(ref, dtype=float).reshape(n, nr)
    s0 = np.concatenate([np.zeros(3), np.asarray(c0, dtype=float).ravel(), [0.0]])
    _, out = one.mapaccum(n)(s0, np.vstack([t, ref.T]))
    out = np.asarray(out)
    return {"t": t, "x": out[:3].T, "angle": out[0], "u": out[3]}


def metrics(t: np.ndarray, angle: np.ndarray, u: np.ndarray, rho: np.ndarray) -> dict[str, Any]:
    """Tracking error RMS (rad), peak |error| after the load step (rad), settling times
    (reference: into 2 % of the step, after :data:`T_REF`, judged before the load; load: into
    2 mrad after :data:`T_LOAD`; inf if still outside at the end of the window), the
    overshoot above the setpoint before the load (rad), the final error (rad), RMS and peak
    voltage (V), the peak rate (V/s) and the fraction of samples at the magnitude limit and
    at the rate limit."""
    e = angle - rho
    du = np.abs(np.diff(u, prepend=0.0))

    def settle(start: float, end: float, band: float) -> float:
        sel = (t >= start) & (t < end)
        out = np.flatnonzero(np.abs(e[sel]) > band)
        if out.size and out[-1] == np.count_nonzero(sel) - 1:
            return math.inf  # still outside the band at the end of the window
        return 0.0 if out.size == 0 else float(t[sel][out[-1]] + TS - start)

    after = t >= T_LOAD
    return {"rms_error": float(np.sqrt(np.mean(e ** 2))),
            "peak_load_error": float(np.max(np.abs(e[after]))),
            "settle_ref": settle(T_REF, T_LOAD, SETTLE_BAND * ANGLE),
            "settle_load": settle(T_LOAD, t[-1] + TS, LOAD_BAND),
            "overshoot": float(max(np.max(angle[(t >= T_REF) & (t < T_LOAD)]) - ANGLE, 0.0)),
            "final_error": float(e[-1]),
            "rms_u": float(np.sqrt(np.mean(u ** 2))), "max_u": float(np.max(np.abs(u))),
            "max_rate": float(np.max(du) / TS),
            "at_magnitude": float(np.mean(np.abs(u) >= U_MAX * (1 - 1e-12))),
            "at_rate": float(np.mean(du >= RATE_LIMIT * TS * (1 - 1e-9)))}


def _run(name: str, scenario: str, spec: Any, plant: Any, *, full: bool = False
         ) -> dict[str, np.ndarray]:
    from ..simulation import simulate

    n = int(round(T_FINAL / TS))
    t = np.arange(n) * TS
    ref = reference(scenario, t)
    if name.startswith("dobc"):
        ctrl = dobc_controller(int(name[-1]), spec)
        res = simulate(plant, ctrl, t_final=T_FINAL, exogenous=load_torque(),
                       reference=lambda tt: float(reference(scenario, tt)[0, 0]),
                       integrator="rk", substeps=SUBSTEPS)
        out = {"t": res.t[:n], "angle": res.z[:n, 0], "u": res.u[:n, 0], "rho": ref[:, 0]}
        return out | ({"y": res.y[:n]} if full else {})
    step = pid_step(pid_tuning(spec.model)) if name == "pid" else adrc_step(adrc_design())
    out = run_loop(plant, step, np.zeros(step.numel_in(0)), ref)
    return {"t": t, "angle": out["angle"], "u": out["u"], "rho": ref[:, 0]}


def study(controllers: tuple[str, ...] = CONTROLLERS,
          scenarios: tuple[str, ...] = SCENARIOS) -> dict[str, Any]:
    """Every controller on every scenario: ``{"runs": {scenario: {controller: signals}},
    "metrics": {scenario: {controller: metrics}}, "pid": tuning, "adrc": design numbers}``."""
    spec = motor_spec()
    plant = servo_plant(spec.model)
    runs = {s: {c: _run(c, s, spec, plant) for c in controllers} for s in scenarios}
    mets = {s: {c: metrics(r["t"], r["angle"], r["u"], r["rho"]) for c, r in rs.items()}
            for s, rs in runs.items()}
    ad = adrc_design()
    return {"runs": runs, "metrics": mets, "pid": pid_tuning(spec.model),
            "adrc": {k: ad[k] for k in ("omega_c", "omega_o", "b0", "gains")}
            | {"L": ad["L"].ravel().tolist()}}


def gamma_sweep(gammas: tuple[float, ...] = (1e-3, 1e-4, 1e-5), scenario: str = "step"
                ) -> dict[float, dict[str, dict[str, Any]]]:
    """The DOBC r = 0 and r = 1 with other cost weights gamma (the model file's is 1e-3),
    same ESO, filter and limits, on ``scenario``: ``{gamma: {"dobc_r0": metrics, ...}}``.
    A smaller gamma buys a stiffer loop (and more voltage) for the friction to work
    against."""
    import dataclasses

    spec = motor_spec()
    plant = servo_plant(spec.model)
    out: dict[float, dict[str, dict[str, Any]]] = {}
    for g in gammas:
        sp = dataclasses.replace(spec, gamma=float(g))
        runs = {c: _run(c, scenario, sp, plant) for c in ("dobc_r0", "dobc_r1")}
        out[float(g)] = {c: metrics(r["t"], r["angle"], r["u"], r["rho"])
                         for c, r in runs.items()}
    return out


def c_package(out_dir: Path) -> Any:
    """``dobsym design`` of the shipped ``dc_motor_servo.toml`` (the motor, r = 1, the 20 rad/s
    reference filter, 12 V, 200 V/s, C in absolute units around angle = 0.5 rad) into
    ``out_dir``: the :class:`~dobsym.design_job.DesignResult` (``.package`` the C package)."""
    from ..job import run_design

    return run_design(motor_spec("dc_motor_servo"), out_dir)


def c_replay(result: Any, scenario: str = "step") -> dict[str, np.ndarray]:
    """The C step of :func:`c_package` on the study's DOBC r = 1 run of ``scenario`` (the
    friction motor under the load step, :func:`dobsym.simulate`): fed the run's measured y and
    reference in absolute units, and the run's previous input (``set_applied_input``), it
    should give the run's u.
    Returns ``u_python``, ``u_c`` and the run's t."""
    from ..deploy import run_c

    run = _run("dobc_r1", scenario, motor_spec(), servo_plant(), full=True)
    spec = result.spec
    x_op = np.asarray(spec.operating_point["x_op"], dtype=float)
    y_op = np.asarray(spec.model.Cy, dtype=float) @ x_op
    ref_op = x_op[0]  # Sr ref_op = Cz x_op with Sr = [1]
    u_prev = np.concatenate([[0.0], run["u"][:-1]])[:, None]  # applied before step k (u_op = 0)
    c = run_c(result.package, run["y"] + y_op, u_applied=u_prev,
              ref=(run["rho"] + ref_op)[:, None])
    return {"t": run["t"], "u_python": run["u"], "u_c": np.asarray(c.u).reshape(-1)}


LABELS = {"dobc_r0": "DOBC r = 0", "dobc_r1": "DOBC r = 1", "pid": "PID (SIMC)",
          "adrc": "LADRC (bandwidth)"}


def _secs(v: float) -> str:
    return f"{v:.2f}" if math.isfinite(v) else "not settled"


def _finite(v: Any) -> Any:
    """JSON without Infinity: a settling time that did not happen is null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    return None if isinstance(v, float) and not math.isfinite(v) else v


def markdown(out: Mapping[str, Any]) -> str:
    """The metrics of :func:`study` as a Markdown table, one row per scenario and controller."""
    p = out["pid"]
    a = out["adrc"]
    rows = [f"DC motor servo at 1 kHz, |u| <= {U_MAX:g} V, |du/dt| <= {RATE_LIMIT:g} V/s, "
            f"Coulomb friction {FRICTION * 1e3:g} mN m, load step {LOAD * 1e3:g} mN m at "
            f"{T_LOAD:g} s. PID (SIMC, tau_c = theta): K = {p['K']:.4g} V/rad, "
            f"Ti = {p['Ti']:.4g} s, Td = {p['Td']:.4g} s; LADRC: omega_c = {a['omega_c']:g}, "
            f"omega_o = {a['omega_o']:g} rad/s, b0 = {a['b0']:g}.", "",
            "| scenario | controller | RMS error (mrad) | peak error after load (mrad) | "
            "settling, reference (s) | overshoot (mrad) | settling, load (s) | "
            "final error (mrad) | RMS u (V) | max u (V) | at |u| limit | at rate limit |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s, ms in out["metrics"].items():
        for c, m in ms.items():
            rows.append(f"| {s} | {LABELS[c]} | {m['rms_error'] * 1e3:.1f} | "
                        f"{m['peak_load_error'] * 1e3:.2f} | {_secs(m['settle_ref'])} | "
                        f"{m['overshoot'] * 1e3:.1f} | "
                        f"{_secs(m['settle_load'])} | {m['final_error'] * 1e3:+.2f} | "
                        f"{m['rms_u']:.2f} | {m['max_u']:.2f} | {m['at_magnitude']:.1%} | "
                        f"{m['at_rate']:.1%} |")
    return "\n".join(rows)


def figures(out: Mapping[str, Any]) -> dict[str, Any]:
    """Matplotlib figures of :func:`study`: ``"signals"`` (angle and reference, error,
    voltage against time; one column per scenario, the controllers overlaid) and
    ``"load"`` (the error around the load step, zoomed)."""
    import matplotlib.pyplot as plt

    runs = out["runs"]
    scen = list(runs)
    fig, axes = plt.subplots(3, len(scen), figsize=(6.5 * len(scen), 8), sharex=True,
                             squeeze=False)
    for j, s in enumerate(scen):
        first = next(iter(runs[s].values()))
        axes[0, j].plot(first["t"], first["rho"], "k:", lw=1.2, label="reference")
        for c, r in runs[s].items():
            axes[0, j].plot(r["t"], r["angle"], label=LABELS[c])
            axes[1, j].plot(r["t"], 1e3 * (r["angle"] - r["rho"]), label=LABELS[c])
            axes[2, j].plot(r["t"], r["u"], label=LABELS[c])
        axes[0, j].set_title(f"{s} reference, load step at {T_LOAD:g} s")
        axes[1, j].set_ylim(-60, 60)
        axes[2, j].axhline(U_MAX, color="gray", ls="--", lw=0.8)
        axes[2, j].axhline(-U_MAX, color="gray", ls="--", lw=0.8)
        axes[2, j].set_xlabel("t (s)")
    for ax, lab in zip(axes[:, 0], ("angle (rad)", "error (mrad)", "voltage (V)"), strict=True):
        ax.set_ylabel(lab)
    axes[0, 0].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    zoom, zax = plt.subplots(1, len(scen), figsize=(6.5 * len(scen), 3.2), squeeze=False)
    for j, s in enumerate(scen):
        for c, r in runs[s].items():
            sel = r["t"] >= T_LOAD - 0.5
            zax[0, j].plot(r["t"][sel], 1e3 * (r["angle"] - r["rho"])[sel], label=LABELS[c])
        zax[0, j].set_title(f"{s}: error after the {LOAD * 1e3:g} mN m load step")
        zax[0, j].set_xlabel("t (s)")
        zax[0, j].set_ylabel("error (mrad)")
    zax[0, 0].legend(fontsize=8)
    zoom.tight_layout()
    return {"signals": fig, "load": zoom}


def reproduce(out_dir: Path, *, progress: Callable[[float, str], None] | None = None) -> str:
    """Run :func:`study`, write ``servo.md``, ``servo.json`` (metrics and tunings),
    ``servo_signals.png`` and ``servo_load.png`` into ``out_dir``; returns the Markdown."""
    import matplotlib.pyplot as plt

    out_path = Path(out_dir)
    out_path.mkdir(parents=True, exist_ok=True)
    report = progress_or_silent(progress)
    report(0.0, "servo: 4 controllers x 2 scenarios")
    out = study()
    text = markdown(out)
    (out_path / "servo.md").write_text(text + "\n")
    data = _finite({k: out[k] for k in ("metrics", "pid", "adrc")})
    (out_path / "servo.json").write_text(json.dumps(data, indent=2) + "\n")
    report(0.8, "figures")
    for name, fig in figures(out).items():
        fig.savefig(out_path / f"servo_{name}.png", dpi=110)
        plt.close(fig)
    report(1.0, "done")
    return text
