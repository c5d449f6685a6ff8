"""How :func:`dobsym.simulate` integrates the plant: the options, the default's choices, its
a-posteriori error check.

The default (``integrator="auto"``) is classical RK4 with a fixed number of substeps per
sampling period, chosen per plant, checked after the run, JIT-compiled when that pays. Its
stated accuracy: the run's error estimate is at most ``rtol`` (default 1e-8), every plant
state's error measured relative to the largest magnitude of that state over the run.

* **substeps** from the fastest mode of what is integrated over one period (the plant, and a
  continuous controller with it): the smallest ``n >= 2`` with
  ``h |lambda|_max <= (120 rtol)^(1/4)`` (0.033 at rtol = 1e-8; at most 0.5),
  ``h = period / n``, the eigenvalues of the right-hand side's Jacobian at the operating point
  and at x0 (:func:`dobsym._simloop.mode_rate`). RK4's error on a mode is
  ``(h lambda)^5 / 120`` of its amplitude per step, ``(h lambda)^4 / 120`` summed over a
  decaying mode's life. When that needs more than 100 substeps (a stiff plant) the run uses
  CVODES with ``rtol``/``atol`` instead and says so in ``result.diagnostics["integrator"]``.
* **the check** (step doubling): after the run, a sample of the recorded periods (all of
  them in a short run; 64 plus every 16th in a long one, every 128th when the loop ran
  compiled, since the check runs in the virtual machine; evenly spaced) is integrated again
  from the recorded loop states with 2n substeps, in one vectorised (``map``) call. With
  Richardson's factor 16/15, ``|x_n - x_2n| 16/15`` estimates each period's local error;
  scaled per state by its largest magnitude over the run and summed over all periods (the
  sample's mean times their number) it estimates the run's error (a bound when the closed
  loop does not amplify errors): ``result.diagnostics["error_estimate"]``. Above ``rtol``,
  the run is made again with the substeps the estimate asks for (error ~ n^-4, 20 % margin),
  or with CVODES when that is more than 100 or the second run is still above (a non-smooth
  plant or input, where RK4 loses its order); with ``substeps`` given, a RuntimeWarning
  names the estimate and suggests substeps instead.
* **compilation** (``compile="auto"``): the RK4 step is JIT-compiled to C when a compiler
  (``$CC``, else ``gcc``) is on the PATH and the run is long enough to pay for it:
  ``steps x substeps x loop-state size >= 200 000`` (about 0.1 s of virtual-machine time;
  compiling costs ~0.3-0.5 s once, then the library is cached on disk, see
  :mod:`dobsym._jitcache`). A failed compilation runs the virtual machine, with the reason
  in ``result.diagnostics["jit"]``.

Measured (tests/test_simulate_default.py): MAGLEV under the sine rail of Fig. 3.2, 1 kHz
sampled r = 2 DOBC, 2 substeps chosen: error 2.5e-11 against RK4 with 64 substeps (CVODES at
rtol 1e-12 agrees to 1e-9), estimate 1.3e-10; the old default, CVODES at rtol 1e-8, is off by
7.7e-6 there.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import weakref
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .._validation import check_choice, check_int, check_positive
from ..errors import ArgumentTypeError, OptionError
from ._jitcache import compiler_found, resolve_compiler
from ._loop import Loop, LoopRun, LoopSpec, build_loop, mode_rate, run_loop

__all__ = ["IntegratorOptions", "Outcome", "choose_compiler", "error_estimate", "plan", "run"]

_INTEGRATORS = ("cvodes", "rk", "auto")
_MIN_SUBSTEPS, _MAX_SUBSTEPS = 2, 100
_RK_SUBSTEPS = 10  # integrator="rk" without substeps (its meaning before "auto")
_AUTO_JIT_WORK = 200_000  # steps x substeps x loop-state size from which "auto" compiles
# the step-doubling sample: 64 + every 16th period (every 128th when the loop is compiled: the
# check runs in the virtual machine, about 10x slower per period than the compiled loop)
_CHECK_ALL, _CHECK_EVERY, _CHECK_EVERY_COMPILED = 64, 16, 128
#: the check's finer loop of each coarse loop (kept while the coarse loop is)
_FINE_LOOPS: weakref.WeakKeyDictionary[Loop, tuple[Loop, dict[int, ca.Function]]] = \
    weakref.WeakKeyDictionary()


@dataclass(frozen=True)
class IntegratorOptions:
    """How :func:`simulate` integrates the plant between samples (validated on construction).

    ``method``: ``"auto"`` (the default: RK4 with substeps chosen from the plant's fastest
    mode and checked by step doubling, its error estimate at most ``rtol`` relative to each
    state's range, CVODES for a stiff plant; see :mod:`dobsym._integrator`), ``"cvodes"`` (BDF
    with relative / absolute tolerances ``rtol`` / ``atol``) or ``"rk"`` (classical RK4 with
    ``substeps`` fixed steps per period, 10 when None). ``substeps``: None chooses
    (``"auto"``) or 10 (``"rk"``).
    ``compile``: ``"auto"`` (with ``method="auto"``: JIT-compile a long run when a compiler
    is found), ``False``, or with ``method="rk"`` ``True`` (``$CC`` or ``gcc``) or a compiler
    command.

    Examples
    --------
    >>> import dobsym
    >>> dobsym.IntegratorOptions().method
    'auto'
    >>> dobsym.IntegratorOptions(method="rk", substeps=4).describe()
    'RK4 (fixed step, 4 steps per period)'
    """

    method: str = "auto"
    rtol: float = 1e-8
    atol: float = 1e-10
    substeps: int | None = None
    compile: bool | str = "auto"

    def __post_init__(self) -> None:
        check_choice("integrator", self.method, _INTEGRATORS)
        object.__setattr__(self, "rtol", check_positive("rtol", self.rtol, error=OptionError))
        object.__setattr__(self, "atol", check_positive("atol", self.atol, error=OptionError))
        if self.substeps is not None:
            object.__setattr__(self, "substeps", check_int("substeps", self.substeps, minimum=1,
                                                           error=OptionError))
        if self.compile == "auto":
            return
        if not isinstance(self.compile, bool | str) or self.compile == "":
            raise ArgumentTypeError(f"compile must be True, False or a C compiler command "
                                    f"(str), or 'auto'; got {self.compile!r}")
        if self.compile is not False and self.method != "rk":
            raise OptionError("compile needs integrator='rk': CVODES cannot be generated as C "
                              "and integrator='auto' compiles by itself (compile='auto'); use "
                              "compile=False, or integrator='rk' with enough substeps")
        resolve_compiler(self.compile)

    @property
    def compiler(self) -> str | None:
        """The compiler command of ``compile`` (None: run in the virtual machine). For
        ``"auto"``: with ``method="auto"``, ``$CC`` or ``gcc`` when found (the run length is
        not known here; :func:`choose_compiler` decides for one run), else None."""
        if self.compile == "auto":
            cc = (os.environ.get("CC") or "gcc").strip()
            return cc if self.method == "auto" and compiler_found(cc) else None
        return resolve_compiler(self.compile)

    @property
    def cvodes(self) -> dict[str, Any]:
        """The CVODES options (also those of ``"auto"``'s stiff fallback; empty for RK4)."""
        if self.method == "rk":
            return {}
        return {"abstol": self.atol, "reltol": self.rtol, "max_num_steps": 100000,
                "disable_internal_warnings": True}

    def describe(self, spec: LoopSpec | None = None) -> str:
        """The method and its tolerance (of the run ``spec`` when given).

        Parameters
        ----------
        spec : LoopSpec, optional
            The run's compiled loop, whose method and substeps (chosen for ``"auto"``) are
            described; default: the options as given.

        Returns
        -------
        str
        """
        method = self.method if spec is None else spec.method
        if method == "cvodes":
            return f"CVODES (BDF, rtol={self.rtol:g}, atol={self.atol:g})"
        if method == "auto":
            return "auto (RK4, substeps from the fastest mode)"
        n = spec.substeps if spec is not None else (self.substeps or _RK_SUBSTEPS)
        return f"RK4 (fixed step, {n} steps per period)"


def plan(opts: IntegratorOptions, spec: LoopSpec, states: list[np.ndarray],
         params: np.ndarray | None) -> tuple[LoopSpec, dict[str, Any]]:
    """The run's integrator: ``spec`` with its method and substeps, and the diagnostics of
    the choice (``integrator``, ``substeps``, ``mode_rate``)."""
    if opts.method == "cvodes":
        spec = dataclasses.replace(spec, method="cvodes", cvodes=opts.cvodes)
        return spec, {"integrator": opts.describe(spec), "substeps": None}
    if opts.method == "rk":
        spec = dataclasses.replace(spec, method="rk", substeps=opts.substeps or _RK_SUBSTEPS)
        return spec, {"integrator": opts.describe(spec), "substeps": spec.substeps}
    if opts.substeps is not None:
        spec = dataclasses.replace(spec, method="rk", substeps=opts.substeps)
        return spec, {"integrator": f"{opts.describe(spec)}; auto, substeps given",
                      "substeps": spec.substeps}
    rate = mode_rate(spec, states, params)
    bound = mode_bound(opts.rtol)
    need = math.ceil(rate / bound - 1e-9) if math.isfinite(rate) else _MAX_SUBSTEPS + 1
    if need > _MAX_SUBSTEPS:
        spec = dataclasses.replace(spec, method="cvodes", cvodes=opts.cvodes)
        return spec, {"integrator": f"{opts.describe(spec)}; auto: stiff plant, fastest mode "
                                    f"|lambda| * period = {rate:.3g} would need {need} RK4 "
                                    f"substeps (> {_MAX_SUBSTEPS})",
                      "substeps": None, "mode_rate": rate, "mode_substeps": None}
    spec = dataclasses.replace(spec, method="rk", substeps=max(_MIN_SUBSTEPS, need))
    return spec, {"integrator": f"{opts.describe(spec)}; auto: fastest mode |lambda| * period "
                                f"= {rate:.3g}", "substeps": spec.substeps, "mode_rate": rate,
                  "mode_substeps": spec.substeps}


def mode_bound(rtol: float) -> float:
    """The largest ``h |lambda|`` per RK4 substep for ``rtol``: ``(120 rtol)^(1/4)``, RK4's
    error on a decaying mode summed over its life (``(h lambda)^4 / 120`` of its amplitude),
    at most 0.5 (0.033 at rtol = 1e-8)."""
    return min(0.5, (120.0 * rtol) ** 0.25)


def choose_compiler(opts: IntegratorOptions, spec: LoopSpec,
                    steps: int) -> tuple[str | None, str]:
    """The compiler of one run and why (``compile="auto"``: a long RK4 run of ``"auto"`` with
    a compiler on the PATH; otherwise the explicit choice)."""
    if opts.compile != "auto":
        cc = opts.compiler
        return cc, "" if cc is not None else "not asked (compile=False)"
    if opts.method != "auto" or spec.method != "rk":
        return None, "not asked" if opts.method != "auto" else "CVODES runs uncompiled"
    cc = (os.environ.get("CC") or "gcc").strip()
    if not compiler_found(cc):
        return None, f"no C compiler ({cc!r} not found)"
    ctrl = spec.controller
    size = spec.nx + (ctrl.eso.l if spec.continuous
                      else ctrl.state_size + spec.buffer_size * spec.m)
    work = steps * spec.substeps * size
    if work < _AUTO_JIT_WORK:
        return None, f"short run (steps x substeps x loop-state size = {work} < {_AUTO_JIT_WORK})"
    return cc, ""


def _check_indices(alive: np.ndarray, every: int) -> np.ndarray:
    """The periods the step-doubling check integrates again: all (short run), else 64 + every
    ``every``-th of the alive ones, evenly spaced (always the first)."""
    idx = np.flatnonzero(alive)
    count = min(idx.size, _CHECK_ALL + idx.size // every)
    if count == idx.size:
        return idx
    return idx[np.unique(np.linspace(0, idx.size - 1, count).round().astype(int))]


def _fine_loop(spec: LoopSpec, coarse: Loop | None) -> tuple[Loop, dict[int, ca.Function]]:
    """The loop with twice the substeps of ``spec`` (and its maps by length), built once per
    ``coarse`` loop (a campaign runs one loop for many runs: its check builds nothing more)."""
    if coarse is not None:
        got = _FINE_LOOPS.get(coarse)
        if got is not None:
            return got
    fine, _ = build_loop(dataclasses.replace(spec, substeps=2 * spec.substeps), None)
    entry: tuple[Loop, dict[int, ca.Function]] = (fine, {})
    if coarse is not None:
        _FINE_LOOPS[coarse] = entry
    return entry


def error_estimate(spec: LoopSpec, raw: LoopRun, t_grid: np.ndarray,
                   inputs: dict[str, np.ndarray], *,
                   compiled: bool = False, coarse: Loop | None = None) -> tuple[float, int]:
    """The step-doubling estimate of an RK4 run's error (module docstring) and the number of
    periods it integrated again (fewer when the run was ``compiled``). ``coarse``: the loop
    that made ``raw`` (its spec is ``spec``), whose finer twin is then built only once."""
    K = min(raw.quads.shape[1], raw.states.shape[1] - 1, raw.samples.shape[1])  # periods run
    alive = raw.samples[-1, :K] > 0.5
    idx = _check_indices(alive, _CHECK_EVERY_COMPILED if compiled else _CHECK_EVERY)
    if idx.size == 0:
        return 0.0, 0
    fine, maps = _fine_loop(spec, coarse)
    args: list[Any] = [raw.states[:, idx], t_grid[idx]]
    for name in fine.inputs:
        a = np.asarray(inputs[name], dtype=float)
        args.append(np.tile(a[:, None], (1, idx.size)) if a.ndim == 1 else a[idx].T)
    if idx.size not in maps:
        maps[idx.size] = fine.step.map(idx.size)
    x2 = np.array(maps[idx.size](*args)[0])[:spec.nx]
    xn = raw.states[:spec.nx, idx + 1]
    X = raw.states[:spec.nx, :K + 1]
    scale = np.max(np.abs(np.where(np.isfinite(X), X, 0.0)), axis=1)
    scale[~(scale > 0)] = 1.0
    with np.errstate(invalid="ignore", over="ignore"):
        diff = np.abs(xn - x2) * (16.0 / 15.0) / scale[:, None]
    diff[~np.isfinite(diff)] = np.inf  # a period that blew up (in either run)
    local = np.max(diff, axis=0)
    return float(np.mean(local) * np.count_nonzero(alive)), int(idx.size)


def suggest_substeps(n: int, estimate: float, tol: float) -> int:
    """Substeps that would bring the estimate under ``tol`` (the error scales as n^-4), with a
    20 % margin (``_MAX_SUBSTEPS + 1`` for a non-finite estimate)."""
    if not math.isfinite(estimate):
        return _MAX_SUBSTEPS + 1
    return max(n + 1, math.ceil(1.2 * n * (estimate / tol) ** 0.25))


@dataclass(eq=False)
class Outcome:
    """What :func:`run` did: the final spec, loop and raw run, the diagnostics, why an
    explicit compilation failed and the warning to issue (None: none)."""

    spec: LoopSpec
    loop: Loop
    raw: LoopRun
    diagnostics: dict[str, Any] = field(default_factory=dict)
    compile_failure: str | None = None
    warning: str | None = None


def check_outcome(opts: IntegratorOptions, out: Outcome, t_grid: np.ndarray,
           inputs: dict[str, np.ndarray], attempt: int) -> LoopSpec | None:
    """The step-doubling check of an ``"auto"`` RK4 run: None when it passes (or warns, with
    ``substeps`` given), else the spec of the next run: RK4 with the substeps the estimate
    asks for after the first run, CVODES when that is too many or after the second."""
    spec, dg = out.spec, out.diagnostics
    t0 = time.perf_counter()
    est, count = error_estimate(spec, out.raw, t_grid, inputs, compiled=out.loop.compiled,
                                coarse=out.loop)
    dg.update(error_estimate=est, check_periods=count,
              check_time=dg.get("check_time", 0.0) + time.perf_counter() - t0)
    if est <= opts.rtol:
        return None
    n = spec.substeps
    more = suggest_substeps(n, est, opts.rtol)
    if opts.substeps is not None:
        out.warning = (f"simulate: the RK4 error estimate {est:.2g} (step doubling, relative to "
                       f"each state's range) exceeds the tolerance rtol = {opts.rtol:g} with "
                       f"{n} substeps per period; pass substeps={more} (or "
                       "integrator='cvodes')")
        return None
    why = f"; {n} substeps gave an error estimate {est:.2g} > rtol = {opts.rtol:g}"
    if more > _MAX_SUBSTEPS or attempt >= 1:
        dg["integrator"] += f"{why}: run again with CVODES"
        return dataclasses.replace(spec, method="cvodes", cvodes=opts.cvodes)
    dg["integrator"] += f"{why}: run again with {more}"
    return dataclasses.replace(spec, substeps=more)


def run(opts: IntegratorOptions, spec: LoopSpec, notes: dict[str, Any], s0: np.ndarray,
        t_grid: np.ndarray, inputs: dict[str, np.ndarray]) -> Outcome:
    """Build, compile (or not), run and, for ``"auto"``, check the loop; run it a second time
    when the check asks for it (module docstring)."""
    dg: dict[str, Any] = {**notes, "build_time": 0.0, "compile_time": 0.0, "run_time": 0.0,
                          "error_estimate": None}
    attempt = 0
    while True:
        compiler, jit_note = choose_compiler(opts, spec, t_grid.size - 1)
        t0 = time.perf_counter()
        loop, why = build_loop(spec, compiler)
        dg["build_time"] += time.perf_counter() - t0 - loop.compile_time
        raw = run_loop(loop, s0, t_grid, inputs)
        dg.update(substeps=spec.substeps if spec.method == "rk" else None,
                  compiled=loop.compiled, jit=loop.origin or why or jit_note,
                  compile_time=dg["compile_time"] + loop.compile_time,
                  run_time=dg["run_time"] + raw.run_time)
        out = Outcome(spec, loop, raw, dg, why if opts.compile != "auto" else None)
        if opts.method != "auto" or spec.method != "rk":
            return out
        spec_next = check_outcome(opts, out, t_grid, inputs, attempt)
        if spec_next is None:
            return out
        spec, attempt = spec_next, attempt + 1
