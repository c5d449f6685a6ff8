"""Verification of the generated C against the Python/CasADi step it was generated from.

:func:`record_trace` runs a sampled controller in closed loop with its linear design model;
:func:`verify_c` builds the package of :func:`dobsym.generate_c` with the machine's compiler
through its Makefile, replays the trace through a C harness (:func:`run_c`) and compares with
the Python step. Either precision must stay, entry by entry and sample by sample, within
``ROUNDOFF_SAFETY`` times the a priori round-off bound of :func:`roundoff_bound` for that
trace (plus the rounding of the unit conversions at the C boundary when the controller has
an operating point): never a fixed constant, since the Python side runs numpy's BLAS, whose
summation order (and so its last bits) differs between CPUs and OpenBLAS kernels.
Every kind of sampled controller (:class:`~dobsym.SampledController`) is verified the same
way. A loop that is not stable (``controller.sampled_loop()``) cannot be verified on a trace
of finite length and is refused with its spectral radius.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._linalg import zoh
from .._validation import as_vector, check_choice, check_instance, check_int
from ..controllers import SampledController, abs_power_sum, check_controller, linear_map
from ..errors import CBuildError, DesignError, ModelError
from ._codegen import (
    STRICT_CFLAGS,
    CPackage,
    Precision,
    _fill,
    _template,
    generate_c,
    ref_values,
)

__all__ = ["CRun", "CVerification", "ClosedLoopTrace", "ROUNDOFF_SAFETY", "record_trace",
           "roundoff_bound", "run_c", "verify_c"]

#: Safety factor on the first-order round-off bound in :func:`verify_c`: the bound neglects
#: terms of order (k eps)^2, far below a factor of 2 for any step dobsym builds.
ROUNDOFF_SAFETY = 2.0


def __getattr__(name: str) -> Any:
    if name == "DOUBLE_RTOL":  # the fixed tolerance verify_c used before the bound
        import warnings

        warnings.warn("dobsym.verify.DOUBLE_RTOL is deprecated: verify_c compares with the "
                      "a priori round-off bound (CVerification.tolerance_rel)",
                      DeprecationWarning, stacklevel=2)
        return 1e-12
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

_UNIT_ROUNDOFF = {"double": 2.0**-53, "float": 2.0**-24}


@dataclass(frozen=True, eq=False)
class ClosedLoopTrace:
    """A closed-loop run of a sampled controller on its linear design model (time-major).

    ``eta[k]`` is the carried state fed to the step at sample k, ``u_prev[k]`` the input applied
    over the previous period, ``u[k]`` and ``eta_next[k]`` the step's outputs; ``saturated[k]``
    tells whether a limit was active in ``u[k]``.
    """

    t: np.ndarray  # (N,)
    x: np.ndarray  # (N, n) plant state at t_k
    w: np.ndarray  # (N, q) disturbance held over [t_k, t_k+1)
    y: np.ndarray  # (N, p)
    u_prev: np.ndarray  # (N, m)
    eta: np.ndarray  # (N, state_size): l, or l + d m for a PredictorController
    u: np.ndarray  # (N, m)
    eta_next: np.ndarray  # (N, state_size)
    saturated: np.ndarray  # (N,) bool
    ref: np.ndarray | None = None  # (N, reference_size): the step's reference argument


@dataclass(frozen=True, eq=False)
class CRun:
    """Outputs of the C step on a sequence of samples (:func:`run_c`), time-major."""

    rc: np.ndarray  # (N,) return codes
    u: np.ndarray  # (N, m)
    eta: np.ndarray  # (N, l) state after each step
    rc_applied: np.ndarray | None = None  # (N,) codes of <name>_set_applied_input (0: own mode)


@dataclass(frozen=True, eq=False)
class CVerification:
    """Result of :func:`verify_c`: the compiled C against the Python/CasADi step.

    ``max_abs_diff`` is the largest absolute difference over the trace and over every entry of
    u and of the carried state; ``max_rel_diff`` divides each entry's largest difference by that
    entry's peak magnitude over the trace. ``bound_u`` / ``bound_eta`` are the a priori
    round-off bounds of :func:`roundoff_bound` (per entry, with the boundary conversions of an
    operating point) and ``bound_rel`` their relative size; ``safety`` the factor applied
    (:data:`ROUNDOFF_SAFETY`) and ``tolerance_rel`` = safety x bound_rel. ``passed``: every
    entry of u and of the carried state within safety x its bound at every sample.
    """

    package: CPackage
    cflags: str
    steps: int
    max_abs_diff: float
    max_rel_diff: float
    bound_u: np.ndarray
    bound_eta: np.ndarray
    bound_rel: float
    tolerance_rel: float
    passed: bool
    saturated_steps: int
    trace: ClosedLoopTrace
    c: CRun
    build_log: str
    safety: float = ROUNDOFF_SAFETY


# --------------------------------------------------------------------------- closed-loop trace


def _default_disturbance(horizon: float, q: int) -> Callable[[float], np.ndarray]:
    t_on, rise = 0.1 * horizon, 0.05 * horizon
    omega = 2 * np.pi * 3.0 / horizon

    def w(t: float) -> np.ndarray:
        s = np.clip((t - t_on) / rise, 0.0, 1.0)
        smooth = s * s * (3 - 2 * s)
        return np.array([smooth + 0.5 * np.sin(omega * t + j) for j in range(q)])

    return w


def record_trace(
    controller: SampledController,
    steps: int = 1000,
    *,
    disturbance: Callable[[float], object] | None = None,
    x0: ArrayLike | None = None,
    noise: float = 0.0,
    seed: int = 0,
    reference: Callable[[float], object] | ArrayLike | None = None,
) -> ClosedLoopTrace:
    """Run the sampled controller in closed loop with its linear design model (2.8) / (5.1).

    The plant ``x' = A x + Bu u + Bw w`` is discretized exactly with u and w held over each
    period; with an input delay h = d Ts (5.1) the plant sees ``u(t) = u_{k-d}`` on
    [t_k, t_{k+1}) (zero before t = 0); ``y_k = Cy x_k`` (plus white noise); the controller
    ``step`` closes the loop, fed the input it applied.

    Parameters
    ----------
    controller : SampledController
        The sampled controller whose ``step`` closes the loop.
    steps : int
        Number of samples N of the trace (>= 1, default 1000; horizon N Ts).
    disturbance : callable, optional
        ``disturbance(t) -> w`` (q,); default a smooth step at 10 % of the horizon plus a
        sinusoid of three periods per horizon in every channel.
    x0 : array_like (n,), optional
        Initial plant state (default zero).
    noise : float
        Standard deviation of the white noise on every entry of y_k (default 0: none).
    seed : int
        Seed of the noise generator (``numpy.random.default_rng``; default 0).
    reference : callable or array_like (steps, reference_size), optional
        The reference argument of a controller with a reference input (model coordinates;
        ``reference(t)`` or samples); default a unit step at 30 % of the horizon in every
        entry of rho. Refused (ModelError) for a controller without a reference input.

    Returns
    -------
    ClosedLoopTrace

    See Also
    --------
    verify_c : Replays such a trace through the compiled C.
    roundoff_bound : The a priori round-off bound along a trace.
    simulate : The closed loop on a nonlinear or continuous-time plant.
    """
    ctrl = check_controller(controller, "record_trace")
    N = check_int("steps", steps)
    if N == 0:
        raise ModelError("steps must be at least 1; got 0")
    step, _, Ts = ctrl.sampled_parts("record_trace")
    law = ctrl.law
    if law is None:  # pragma: no cover - every sampled controller has a law
        raise ModelError("record_trace needs the controller's law")
    model = ctrl.model
    n, m, q, p, ns = model.n, model.m, model.q, model.p, ctrl.state_size
    register = [np.zeros(m) for _ in range(ctrl.plant_delay_samples())]
    Ad, Bd = zoh(model.A, np.hstack([model.Bu, model.Bw]), Ts)
    wfun = disturbance if disturbance is not None else _default_disturbance(N * Ts, q)
    x = np.zeros(n) if x0 is None else as_vector("x0", x0, size=n)
    rng = np.random.default_rng(seed)
    out: dict[str, list[Any]] = {
        k: [] for k in ("t", "x", "w", "y", "u_prev", "eta", "u", "eta_next", "sat")
    }
    eta = np.zeros(ns)
    u_prev = np.zeros(m)
    refs = _reference_samples(ctrl, reference, N, Ts)
    for k in range(N):
        t = k * Ts
        w = as_vector("disturbance(t)", np.atleast_1d(np.asarray(wfun(t), dtype=float)),
                      size=q)
        y = model.Cy @ x + (noise * rng.standard_normal(p) if noise else 0.0)
        args = (eta, y, u_prev) if refs is None else (eta, y, u_prev, refs[k])
        eta_next, u = (np.asarray(v, dtype=float).reshape(-1) for v in step(*args))
        u_raw = np.asarray(law(*args), dtype=float).reshape(-1)
        for key, val in (("t", t), ("x", x), ("w", w), ("y", y), ("u_prev", u_prev),
                         ("eta", eta), ("u", u), ("eta_next", eta_next)):
            out[key].append(val)
        out["sat"].append(bool(np.any(np.abs(u - u_raw) > 1e-12 * (1 + np.abs(u_raw)))))
        register.append(u)
        x = Ad @ x + Bd @ np.concatenate([register.pop(0), w])
        eta, u_prev = eta_next, u
    arrays = {k: np.array(v) for k, v in out.items()}
    for a in arrays.values():
        a.flags.writeable = False
    return ClosedLoopTrace(
        t=arrays["t"], x=arrays["x"], w=arrays["w"], y=arrays["y"], u_prev=arrays["u_prev"],
        eta=arrays["eta"], u=arrays["u"], eta_next=arrays["eta_next"], saturated=arrays["sat"],
        ref=refs,
    )


def _reference_samples(ctrl: SampledController, reference: object, N: int,
                       Ts: float) -> np.ndarray | None:
    """(N, reference_size) reference arguments of the trace (None without a reference)."""
    nr = ctrl.reference_size
    if nr == 0:
        if reference is not None:
            raise ModelError("reference needs a controller with a reference input")
        return None
    if reference is None:
        R = np.zeros((N, nr))
        R[int(0.3 * N):, : ctrl.reference.channels] = 1.0  # type: ignore[union-attr]
    elif callable(reference):
        R = np.array([as_vector("reference(t)", np.atleast_1d(np.asarray(
            reference(k * Ts), dtype=float)), size=nr) for k in range(N)])
    else:
        arr = np.asarray(reference, dtype=float)
        if arr.size != N * nr or not np.all(np.isfinite(arr)):
            raise ModelError(f"reference must be a function of t or finite samples of shape "
                             f"({N}, {nr}); got shape {arr.shape}")
        R = arr.reshape(N, nr)
    R.flags.writeable = False
    return R


# --------------------------------------------------------------------------- round-off bound


def roundoff_bound(
    controller: SampledController, trace: ClosedLoopTrace, precision: Precision
) -> tuple[np.ndarray, np.ndarray]:
    """First-order a priori bound on |C - Python| for u and for the carried state eta.

    Standard model of floating-point arithmetic (Higham, *Accuracy and Stability of Numerical
    Algorithms*, Sec. 3.1): a sum of k products computed in unit roundoff eps, with the inputs
    and the constants rounded to the working type, errs by at most gamma_{k+2} times the sum of
    the absolute products, gamma_k = k eps / (1 - k eps). Along the trace (inputs y_k, u_prev_k
    fed to both) the state error obeys e_{k+1} = Phi (e_k + d1_k) + d2_k, so
    |e_k| <= sum_i |Phi^i| max_j (|Phi| |d1_j| + |d2_j|); u = clamp(K eta_hat) adds |K| |d1| and
    the rounding of K eta_hat and of the limits (the clamp is 1-Lipschitz). The unit roundoff
    of the Python reference (double) is added to that of the C build. Each controller kind
    supplies its step's bound (``controller.roundoff_bound``); with an operating point the
    rounding of the unit conversions at the C boundary is added (absolute y, u_prev, ref in,
    u + u_op out), propagated through the step's linear maps. The bound holds for any
    summation order, so it bounds the difference between any two double evaluations of the
    step (the C, CasADi's virtual machine, the runtime's ``numpy.dot``).

    Parameters
    ----------
    controller : SampledController
        The sampled controller whose step is bounded.
    trace : ClosedLoopTrace
        The run along which the bound holds (:func:`record_trace` of the same controller):
        its carried states, samples, previous inputs and reference arguments.
    precision : {"double", "float"}
        The floating-point type of the C build (unit roundoff 2^-53 or 2^-24).

    Returns
    -------
    bound_u : ndarray (m,)
        Bound on |C - Python| for each entry of u, over every sample of the trace.
    bound_eta : ndarray (state_size,)
        Bound on |C - Python| for each entry of the carried state after a step.

    See Also
    --------
    verify_c : Compares the compiled C with the Python step against this bound.
    record_trace : The trace the bound is computed along.
    generate_c : The C package whose arithmetic is bounded.
    """
    check_choice("precision", precision, ("double", "float"))
    ctrl = check_controller(controller, "roundoff_bound")
    check_instance("trace", trace, ClosedLoopTrace)
    eps = _UNIT_ROUNDOFF[precision] + _UNIT_ROUNDOFF["double"]
    if ctrl.reference is not None:  # the reference path: its arguments along the trace
        bu, be = ctrl.roundoff_bound(trace.eta, trace.y, trace.u_prev,  # type: ignore[call-arg]
                                     eps, ref=trace.ref)
    else:
        bu, be = ctrl.roundoff_bound(trace.eta, trace.y, trace.u_prev, eps)
    cu, ce = _boundary_bound(ctrl, trace, eps)
    return bu + cu, be + ce


def _boundary_bound(ctrl: SampledController, tr: ClosedLoopTrace,
                    eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Extra bound on |C - Python| from the unit conversions at the C boundary.

    With an operating point the C step takes absolute y, u_prev (and ref) and subtracts the
    operating point, and returns u + u_op; the Python side forms the absolute samples and
    subtracts u_op back. Each conversion rounds by at most eps (|absolute| + |operating
    point|) per entry (delta_k). These input errors enter the step's linear maps: the carried
    state by e_{k+1} = J_eta e_k + J_in delta_k, bounded by
    sum_i |J_eta^i| max_k(sum |J_in| delta_k),
    u by |L_eta| e + sum |L_in| delta (the clamp is 1-Lipschitz, so the unclamped law's maps
    bound it; a register entry that takes the clamped u is bounded by the law's row), plus
    twice the rounding of u + u_op. Zero without an operating point.
    """
    op = ctrl.operating_point
    ns, m = tr.eta.shape[1], tr.u.shape[1]
    if op is None or op.is_zero:
        return np.zeros(m), np.zeros(ns)
    sizes = ctrl.step_sizes()
    law = ctrl.law
    if law is None:  # pragma: no cover - every sampled controller has a law
        raise ModelError("the boundary bound needs the controller's law")
    step = ctrl.sampled_parts("roundoff_bound")[0]
    J = linear_map(step, sizes)
    S = abs_power_sum(J[0])  # sum_i |J_eta^i| of the signed map
    J = [np.abs(a) for a in J]
    L = [np.abs(a) for a in linear_map(law, sizes)]
    if ctrl.delay_samples:  # the register's newest entry takes the clamped u (DOBP step)
        for Ji, Li in zip(J, L, strict=True):
            Ji[ns - m:] = np.maximum(Ji[ns - m:], Li)
    if ctrl.rate_limit is not None:  # u in [u_prev - rate Ts, u_prev + rate Ts]
        L[2] = L[2] + np.eye(m)
    ins = [tr.y, tr.u_prev] + ([] if tr.ref is None else [tr.ref])
    ops = [op.y_op, op.u_op] + ([] if tr.ref is None else [op.ref_op])
    delta = [eps * (np.abs(x + o) + np.abs(o)) for x, o in zip(ins, ops, strict=True)]
    into_state = np.sum([d @ Ji.T for d, Ji in zip(delta, J[1:], strict=True)], axis=0)
    into_u = np.sum([d @ Li.T for d, Li in zip(delta, L[1:], strict=True)], axis=0)
    E = S @ into_state.max(axis=0)
    u_abs = np.abs(tr.u + op.u_op) + np.abs(op.u_op)
    du = L[0] @ E + into_u.max(axis=0) + 2 * eps * u_abs.max(axis=0)
    return du, E


# --------------------------------------------------------------------------- build and run


def _make(pkg: CPackage, target: str, *, cflags: str, cc: str, make: str) -> str:
    cmd = [make, "-B", "-C", str(pkg.out_dir), f"CC={cc}", f"CFLAGS={cflags}", target]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except FileNotFoundError as exc:
        raise CBuildError(f"cannot run {make!r}: {exc}", status=None) from exc
    log = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise CBuildError(
            f"building {target!r} of {pkg.name} failed (make exit status {proc.returncode}):\n"
            f"{log}", status=proc.returncode, log=log)
    return log


def _fmt_rows(rows: np.ndarray) -> str:
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in rows) + "\n"


def run_c(
    package: CPackage,
    y: ArrayLike,
    *,
    u_applied: ArrayLike | None = None,
    eta0: ArrayLike | None = None,
    u_prev0: ArrayLike | None = None,
    cflags: str = STRICT_CFLAGS,
    cc: str = "gcc",
    make: str = "make",
    wrapper: tuple[str, ...] = (),
    ref: ArrayLike | None = None,
) -> CRun:
    """Run the compiled C step on the samples ``y`` (N, p) through the C harness.

    Parameters
    ----------
    package : CPackage
        The package of :func:`generate_c` (the harness is written and built in its
        ``out_dir``).
    y : array_like (N, p)
        The samples, in the units of the C boundary (absolute with an operating point).
        Non-finite or out-of-range entries are passed through (they exercise the error path).
    u_applied : array_like (N, m), optional
        Replay of a recorded trace: ``<name>_set_applied_input`` is called with row k before
        step k (a row it refuses, e.g. NaN, leaves the step's own output in place; its
        return code is ``CRun.rc_applied``). Default: the step feeds back its own output.
    eta0, u_prev0 : array_like (state_size,), array_like (m,), optional
        The initial carried state and previous input (zeros by default).
    cflags : str
        Flags the harness is (re)built with (default :data:`STRICT_CFLAGS`).
    cc, make : str
        The C compiler and the make program (default ``"gcc"``, ``"make"``).
    wrapper : tuple of str
        A command prefix, e.g. ``("valgrind", "--error-exitcode=99")`` (default none).
    ref : array_like (N, nr), optional
        The reference argument of each step: required when the package has a reference
        input (``package.nr``), refused otherwise.

    Returns
    -------
    CRun

    See Also
    --------
    generate_c : Writes the package that is run.
    verify_c : Builds, runs and checks the package against the Python step.
    record_trace : A closed-loop trace to replay.
    """
    Y = np.atleast_2d(np.asarray(y, dtype=float))
    if Y.shape[1] != package.ny:
        raise ModelError(f"y must have {package.ny} columns (p = {package.ny}); got {Y.shape}")
    N = Y.shape[0]
    e0 = np.zeros(package.nx) if eta0 is None else as_vector(
        "eta0", eta0, size=package.nx)
    u0 = np.zeros(package.nu) if u_prev0 is None else as_vector(
        "u_prev0", u_prev0, size=package.nu)
    mode = "own"
    lines = Y
    if package.nr:
        if ref is None:
            raise ModelError(f"ref must be given: the package has a reference input of "
                             f"{package.nr}")
        Rf = np.asarray(ref, dtype=float).reshape(N, package.nr)
        lines = np.hstack([Y, Rf])
    elif ref is not None:
        raise ModelError("ref must be None: the package has no reference input")
    if u_applied is not None:
        U = np.atleast_2d(np.asarray(u_applied, dtype=float))
        if U.shape != (N, package.nu):
            raise ModelError(f"u_applied must have shape {(N, package.nu)}; got {U.shape}")
        lines = np.hstack([lines, U])
        mode = "replay"
    harness = package.out_dir / "harness.c"
    harness.write_text(_fill(_template("harness.c.in"), ref_values(package.name, package.nr)),
                       encoding="utf-8")
    _make(package, "harness", cflags=cflags, cc=cc, make=make)
    exe = package.out_dir / f"{package.name}_harness"
    text = _fmt_rows(np.concatenate([e0, u0])[None, :]) + _fmt_rows(lines)
    proc = subprocess.run([*wrapper, str(exe), mode], input=text, capture_output=True,
                          text=True, timeout=600)
    if proc.returncode != 0:
        raise CBuildError(f"the harness of {package.name} failed (exit status "
                          f"{proc.returncode}):\n{proc.stderr[-4000:]}", status=proc.returncode,
                          log=proc.stderr)
    out = np.array([[float(v) for v in row.split()] for row in proc.stdout.splitlines()])
    out = out.reshape(N, 2 + package.nu + package.nx)
    return CRun(rc=out[:, 0].astype(int), u=out[:, 2 : 2 + package.nu],
                eta=out[:, 2 + package.nu :], rc_applied=out[:, 1].astype(int))


def _absolute(ctrl: SampledController, tr: ClosedLoopTrace) -> tuple[
        np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """The trace's y, applied inputs and references in the units of the C boundary (absolute
    with an operating point, :meth:`SampledController.boundary_step`), and u_op."""
    op = ctrl.operating_point
    if op is None or op.is_zero:
        return tr.y, tr.u_prev, tr.ref, np.zeros(tr.u.shape[1])
    ref = None if tr.ref is None else tr.ref + op.ref_op
    return tr.y + op.y_op, tr.u_prev + op.u_op, ref, op.u_op


def _rel(diff: np.ndarray, ref: np.ndarray) -> np.ndarray:
    peak = np.abs(ref).max(axis=0)
    dmax = diff.max(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(peak > 0, dmax / np.where(peak > 0, peak, 1.0),
                        np.where(dmax > 0, np.inf, 0.0))


def verify_c(
    controller: SampledController,
    out_dir: str | os.PathLike[str],
    *,
    steps: int = 1000,
    name: str = "dobsym_controller",
    precision: Precision = "double",
    trace: ClosedLoopTrace | None = None,
    cflags: str = STRICT_CFLAGS,
    cc: str = "gcc",
    make: str = "make",
    input_max: float | None = None,
) -> CVerification:
    """Generate, build and run the C step; compare it with the Python/CasADi step.

    The package is (re)generated into ``out_dir`` by :func:`generate_c` (so what is verified is
    what ships), built through its Makefile with ``make CFLAGS=<cflags>`` (warnings are errors
    by default) together with the harness, and fed the samples and applied inputs of a recorded
    closed-loop trace (``trace``, or :func:`record_trace` of ``steps`` samples). Its u and
    carried state are compared with those of ``controller.step`` along the trace.
    ``input_max`` is passed to :func:`generate_c`; by default the package's ``INPUT_MAX`` is
    widened to the peak magnitude of the trace's y and applied inputs when they exceed it (a
    diverging loop: its arithmetic is still checked), never beyond ``STATE_MAX``.

    Parameters
    ----------
    controller : SampledController
        The sampled controller to generate and verify.
    out_dir : path
        Folder the package is generated into and built in (created if needed).
    steps : int
        Samples of the trace recorded when ``trace`` is not given (default 1000).
    name : str
        C identifier of the package (as for :func:`generate_c`; default
        ``"dobsym_controller"``).
    precision : {"double", "float"}
        The C floating-point type of the build (default ``"double"``).
    trace : ClosedLoopTrace, optional
        The closed-loop run to replay (default ``record_trace(controller, steps)``); it must be
        finite.
    cflags : str
        Compiler flags (``make CFLAGS=...``; default :data:`STRICT_CFLAGS`).
    cc, make : str
        The C compiler (CBuildError when not on PATH) and the make program (default
        ``"gcc"``, ``"make"``).
    input_max : float, optional
        ``<NAME>_INPUT_MAX`` of the package (as for :func:`generate_c`); default: widened to
        the trace's peak as described above.

    Returns
    -------
    CVerification
        ``passed`` when every entry of u and of the carried state stays within
        ``ROUNDOFF_SAFETY`` (2) times its a priori round-off bound (:func:`roundoff_bound`,
        plus the boundary conversions of an operating point) at every sample, for a double
        or a float build alike. The bound is computed for this trace, so the verdict does not
        depend on the machine's BLAS kernel; ``tolerance_rel`` reports it relative to each
        signal's peak.

    See Also
    --------
    generate_c : The package that is verified.
    record_trace : The default closed-loop trace.
    roundoff_bound : The bound each difference is compared with.
    run_c : Runs the compiled step on given samples.
    """
    ctrl = check_controller(controller, "verify_c")
    tr = trace if trace is not None else record_trace(ctrl, steps)
    check_instance("trace", tr, ClosedLoopTrace)
    if not np.all(np.isfinite(tr.y)):
        loop = ctrl.sampled_loop()
        if not loop.stable:
            raise DesignError(
                f"the sampled loop of the design model is unstable (spectral radius "
                f"{loop.spectral_radius:.6g} >= 1, slowest mode z = {loop.slowest:.6g}): its "
                "trace diverges and cannot be verified; retune the observer or lower Ts")
        raise ModelError("the trace must be finite (NaN/Inf samples are tested with run_c)")
    if shutil.which(cc) is None:
        raise CBuildError(f"the C compiler {cc!r} was not found on PATH")
    pkg = generate_c(ctrl, out_dir, name=name, precision=precision, input_max=input_max)
    y_abs, u_abs, ref_abs, u_op = _absolute(ctrl, tr)
    peak = float(max(np.abs(y_abs).max(), np.abs(u_abs).max(),
                     0.0 if ref_abs is None else np.abs(ref_abs).max()))
    if input_max is None and pkg.input_max < peak:
        pkg = generate_c(ctrl, out_dir, name=name, precision=precision,
                         input_max=min(peak, pkg.state_max))
    log = _make(pkg, "all", cflags=cflags, cc=cc, make=make)
    run = run_c(pkg, y_abs, u_applied=u_abs, eta0=tr.eta[0], u_prev0=u_abs[0],
                cflags=cflags, cc=cc, make=make, ref=ref_abs)
    if np.any(run.rc != 0):
        k = int(np.flatnonzero(run.rc != 0)[0])
        raise CBuildError(f"the C step returned error {run.rc[k]} at sample {k} of a finite "
                          "trace", status=int(run.rc[k]))
    du = np.abs(run.u - u_op - tr.u)
    de = np.abs(run.eta - tr.eta_next)
    rel = np.concatenate([_rel(du, tr.u), _rel(de, tr.eta_next)])
    bu, be = roundoff_bound(ctrl, tr, precision)
    brel = np.concatenate([_rel(np.broadcast_to(bu, tr.u.shape), tr.u),
                           _rel(np.broadcast_to(be, tr.eta_next.shape), tr.eta_next)])
    # an entry that stays 0 on the trace has no relative size (checked absolutely all the same)
    brel = brel[np.isfinite(brel)] if np.any(np.isfinite(brel)) else np.zeros(1)
    max_rel = float(rel.max())
    tol = ROUNDOFF_SAFETY * float(brel.max())
    passed = bool(np.all(du <= ROUNDOFF_SAFETY * bu) and np.all(de <= ROUNDOFF_SAFETY * be))
    return CVerification(
        package=pkg, cflags=cflags, steps=len(tr.t),
        max_abs_diff=float(max(du.max(), de.max())), max_rel_diff=max_rel,
        bound_u=bu, bound_eta=be, bound_rel=float(brel.max()), tolerance_rel=tol,
        passed=passed, saturated_steps=int(np.sum(tr.saturated)), trace=tr, c=run,
        build_log=log,
    )
