"""The one interface of dobsym's sampled controllers, and what every kind shares.

:class:`SampledController` is what the simulator, the C generator, the verification and the
design job see of a controller: ``Ts``, ``state_size``, ``delay_samples``, the CasADi Functions
``step`` / ``estimate`` / ``law`` (one signature ``(eta, y, u_prev)``), ``initial_state``,
``describe()`` for generated documentation, ``sampled_loop()`` for the stability certificate of
the sampled loop with the design model, and ``roundoff_bound`` for the float build of the C.
None of them tells the kinds apart.
"""

from __future__ import annotations

import copyreg
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._linalg import zoh
from .._validation import as_array, as_vector, check_all_finite, check_instance, samples_of
from ..errors import DesignError, ModelError
from ..model import DisturbedModel
from ..observer import ESO, DiscreteObserver, ObserverGain
from ._io import (
    OperatingPoint,
    ReferenceInput,
    RestState,
    boundary_function,
    rest_state,
)

if TYPE_CHECKING:
    from ._runtime import ControllerRuntime

__all__ = ["Description", "SampledController", "SampledLoop", "check_controller", "clamp",
           "limits"]


def _reduce_eso(eso: ESO) -> tuple[Any, tuple[Any, ...]]:
    """An :class:`~dobsym.ESO` pickles as its constructor call ``ESO(model, r)`` (its slots are
    immutable, so the default pickling cannot restore them); registered here, where every
    controller's pickling passes, because the ESO's own module is not this one's to edit."""
    return (ESO, (eso.model, eso.r))


copyreg.pickle(ESO, _reduce_eso)


def clamp(u: ca.SX, lo: np.ndarray | None, hi: np.ndarray | None) -> ca.SX:
    """u clamped to [lo, hi] entrywise (no bound where None)."""
    if lo is not None:
        u = ca.fmax(u, ca.DM(lo))
    if hi is not None:
        u = ca.fmin(u, ca.DM(hi))
    return u


def limits(
    u_min: ArrayLike | None, u_max: ArrayLike | None, m: int, *, names: tuple[str, str] =
    ("u_min", "u_max"),
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Validated input limits (scalars broadcast to m entries); lower must not exceed upper."""
    out: list[np.ndarray | None] = []
    for name, v in zip(names, (u_min, u_max), strict=True):
        if v is None:
            out.append(None)
            continue
        try:
            b = np.broadcast_to(as_array(name, v, what="vector"), (m,))
        except ValueError as exc:
            if isinstance(exc, ModelError):
                raise
            raise ModelError(f"{name} must be a number or a vector of m = {m} numbers; got "
                             f"{v!r:.60}") from None
        out.append(as_vector(name, b, size=m))
    lo, hi = out
    if lo is not None and hi is not None and np.any(lo > hi):
        raise ModelError(f"{names[0]} must not exceed {names[1]}; got {names[0]} = {lo}, "
                         f"{names[1]} = {hi}")
    return lo, hi


@dataclass(frozen=True)
class Description:
    """A sampled controller in words, for generated documentation and reports.

    ``summary``: lines of the generated C's header comment; ``steps``: the numbered steps of
    its README; ``state``: what the carried state holds; ``headline``: one line for a console
    summary (empty when the title says it all); ``notes``: Markdown lines of a report section
    on what is particular to this kind; ``facts``: JSON-able data of that section, by name.
    """

    title: str
    summary: tuple[str, ...]
    steps: tuple[str, ...]
    state: str
    headline: str = ""
    notes: tuple[str, ...] = ()
    facts: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class SampledLoop:
    """The sampled closed loop of the design model with a controller step (limits inactive).

    ``matrix`` maps the loop state ``[x_k; eta_k; u_{k-D}; ...; u_{k-1}]`` (plant state, the
    controller's carried state, the last D = max(d, 1) inputs, d the plant's input delay in
    samples) to its next value, the plant discretized exactly with its input held (ZOH).
    ``spectral_radius`` < 1: the loop is stable. ``slowest`` is the eigenvalue of largest
    modulus. ``plant_delay_samples`` is d when h = d Ts (-1 for a delay off the sample grid,
    whose period is split, see :meth:`SampledController.sampled_loop`).
    """

    matrix: np.ndarray
    eigenvalues: np.ndarray
    spectral_radius: float
    slowest: complex
    plant_delay_samples: int

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


def linear_map(f: ca.Function, sizes: tuple[int, ...], out: int = 0) -> list[np.ndarray]:
    """Jacobians of output ``out`` of ``f`` with respect to every input (that output is
    linear in them; other outputs, e.g. a clamped u, may not be)."""
    args = [ca.SX.sym(f"a{i}", s) for i, s in enumerate(sizes)]
    o = f.call(args)[out]
    return [np.array(ca.evalf(ca.jacobian(o, a)), dtype=float) for a in args]


class SampledController:
    """The interface shared by every sampled controller (:class:`~dobsym.Controller` built with
    ``Ts``, :class:`~dobsym.PredictorController`).

    Attributes (provided by each kind)
    ----------------------------------
    eso : ESO
    L, K : ndarray
        Observer gain and feedback gain.
    Ts : float
        Sample time (None only for a continuous-time :class:`~dobsym.Controller`, which is
        not a sampled controller: ``sampled_parts`` refuses it).
    method : str
        Hold on y, ``"zoh"`` or ``"foh"``.
    u_min, u_max : ndarray or None
    discrete : DiscreteObserver
    step : casadi.Function
        ``(eta, y, u_prev) -> (eta_next, u)``.
    estimate : casadi.Function
        ``(eta, y, u_prev) -> eta_hat``, the ESO estimate [x_hat; w_hat_r] formed in ``step``.
    law : casadi.Function
        ``(eta, y, u_prev) -> u_raw``, the law before the limits.
    delay_samples : int
        Past inputs the carried state holds for an input delay it compensates (0 without).
    rate_limit : ndarray (m,) or None
        Largest rate of change of each input (units per time unit), applied inside ``step``.
    reference : ReferenceInput or None
        The step's reference argument (``step(eta, y, u_prev, ref)``), see
        :mod:`dobsym._controller_io`; None: the step takes three arguments.
    operating_point : OperatingPoint or None
        x_op, u_op, y_op, ref_op of :meth:`boundary_step` (absolute units at the boundary).
    """

    eso: ESO
    L: np.ndarray
    K: np.ndarray
    Ts: float | None
    method: str
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    discrete: DiscreteObserver | None
    step: ca.Function | None
    estimate: ca.Function | None
    law: ca.Function | None
    delay_samples: int
    rate_limit: np.ndarray | None = None
    reference: ReferenceInput | None = None
    operating_point: OperatingPoint | None = None

    @property
    def model(self) -> DisturbedModel:
        """The design model (its ``delay`` is the plant's input delay h)."""
        return self.eso.model

    @property
    def loop_state_size(self) -> int:
        """Size of the part of ``eta`` in the feedback loop (l + delay_samples m)."""
        return self.eso.l + self.delay_samples * self.eso.m

    @property
    def state_size(self) -> int:
        """Size of the carried state ``eta`` of ``step``: :attr:`loop_state_size`, plus the
        reference filter's state when the controller has one (after the loop part)."""
        ref = self.reference
        return self.loop_state_size + (0 if ref is None else ref.state_size)

    @property
    def reference_size(self) -> int:
        """Width of the step's reference argument ``ref`` (0: the step has none)."""
        ref = self.reference
        return 0 if ref is None else ref.size

    def step_sizes(self) -> tuple[int, ...]:
        """Sizes of the step's arguments: (state_size, p, m[, reference_size])."""
        base = (self.state_size, self.eso.p, self.eso.m)
        return base if self.reference is None else (*base, self.reference_size)

    def boundary_step(self) -> ca.Function:
        """``step`` in absolute units at the boundary of the loop (:mod:`dobsym._controller_io`):
        ``(eta, y, u_prev[, ref]) -> (eta_next, u)`` with y, u_prev, ref and u absolute
        (``step`` itself when the operating point is zero). The generated C is this Function.
        """
        step = self.sampled_parts("boundary_step")[0]
        cached = self.__dict__.get("_boundary_step")
        if cached is None:
            cached = boundary_function(step, self.operating_point)
            self.__dict__["_boundary_step"] = cached
        return cached

    def runtime(self) -> ControllerRuntime:
        """A stateful runtime object mirroring the generated C API, in absolute units:
        ``.step(y, ref=None) -> u``, ``.set_applied_input(u)``, ``.reset(at_rest=...)``
        (:class:`dobsym.ControllerRuntime`)."""
        from ._runtime import ControllerRuntime

        return ControllerRuntime(self)

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write the controller to ``path`` as a dobsym design file (versioned JSON with its
        arrays and a digest); :func:`dobsym.load` reads it back, equal bit for bit.

        Parameters
        ----------
        path : str or os.PathLike
            A new file (an existing one is replaced only with ``overwrite``, and only when
            dobsym wrote it).
        overwrite : bool
            Replace an existing dobsym design file.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        from ._persist import save

        return save(self, path, overwrite=overwrite)

    def rest_state(self, y: ArrayLike, u: ArrayLike, *,
                   ref: ArrayLike | None = None) -> RestState:
        """The controller state at rest at a measured steady state, absolute units: the plant
        rests with measurement ``y`` under the input ``u`` (and some constant disturbance).

        The ESO estimate is the least-squares ``[x; w; 0; ...]`` with ``A x + Bu u + Bw w = 0``
        and ``Cy x = y`` (design model, deviations from the operating point; ModelError when
        (y, u) is no steady state of it); the reference at rest is ``ref`` or, by default, the
        tracked output at rest (``Sr rho = Cz x``, least squares). ``eta`` and ``u_prev`` are
        what ``<name>_init`` and :meth:`ControllerRuntime.reset` take; stepping with
        ``ref`` held then leaves u at ``u`` on the design model (a bumpless start).

        Parameters
        ----------
        y : array_like (p,)
            The measurement at rest, absolute units (the operating point's ``y_op`` is
            subtracted).
        u : array_like (m,)
            The input that holds the plant at rest, absolute units.
        ref : array_like (n_rho,), optional
            The reference at rest (absolute units) of a controller with a reference input;
            default the tracked output at rest. Refused (ModelError) without a reference input.

        Returns
        -------
        RestState
            ``eta``, ``u_prev``, ``ref`` (absolute units) and the steady-state ``residual``.
        """
        return rest_state(self, y, u, ref)

    def to_statespace(self, *, continuous: bool = False, name: str | None = None) -> Any:
        """The controller's linear realisation as a python-control ``StateSpace``: see
        :func:`dobsym.controller_statespace`.

        Parameters
        ----------
        continuous : bool
            The continuous realisation of a continuous-time controller (``Ts=None``); default
            False, the discrete realisation (``dt = Ts``) of a sampled one.
        name : str, optional
            The system's name.
        """
        from ._interop import controller_statespace

        return controller_statespace(self, continuous=continuous, name=name)

    def to_iosystem(self, *, name: str | None = None) -> Any:
        """The controller, limits included, as a python-control ``NonlinearIOSystem``: see
        :func:`dobsym.controller_iosystem`.

        Parameters
        ----------
        name : str, optional
            The system's name.
        """
        from ._interop import controller_iosystem

        return controller_iosystem(self, name=name)

    def initial_state(self, eta_hat0: ArrayLike | None = None, *, u_prev: ArrayLike | None = None,
                      y0: ArrayLike | None = None) -> np.ndarray:  # pragma: no cover - abstract
        """Carried state ``eta`` such that ``step`` forms the estimate ``eta_hat0`` at k = 0.

        Parameters
        ----------
        eta_hat0 : array_like (l,), optional
            The ESO estimate [x_hat; w_hat_r] at k = 0 (model coordinates; default zero).
        u_prev : array_like (m,), optional
            The input applied before t = 0 (default zero).
        y0 : array_like (p,), optional
            The first sample (needed by the FOH realisation; default zero).

        Returns
        -------
        ndarray (state_size,)
        """
        raise NotImplementedError

    def describe(self) -> Description:  # pragma: no cover - abstract
        """The step in words, for generated documentation."""
        raise NotImplementedError

    def roundoff_bound(self, eta: np.ndarray, y: np.ndarray, u_prev: np.ndarray,
                       eps: float) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """First-order bound on the round-off of ``step`` (unit roundoff ``eps``) along a
        trace of carried states, samples and previous inputs: (bound on u, on eta_next).

        Parameters
        ----------
        eta : ndarray (N, state_size)
            The carried state fed to the step at each sample of the trace.
        y : ndarray (N, p)
            The samples of the trace.
        u_prev : ndarray (N, m)
            The previous input fed to the step at each sample.
        eps : float
            The unit roundoff of the arithmetic (that of the C build plus the reference's).

        Returns
        -------
        bound_u : ndarray (m,)
        bound_eta : ndarray (state_size,)
            Entrywise bounds over every sample of the trace.
        """
        raise NotImplementedError

    def with_gain(self, K: ArrayLike) -> SampledController:  # pragma: no cover - abstract
        """The same controller (observer, sampling, limits) with another feedback gain K.

        Parameters
        ----------
        K : array_like
            The new feedback gain, of the shape the controller kind takes.
        """
        raise NotImplementedError

    def sampled_parts(self, what: str) -> tuple[ca.Function, DiscreteObserver, float]:
        """``(step, discrete, Ts)``, or a ModelError naming ``what`` for a continuous-time
        controller.

        Parameters
        ----------
        what : str
            The name of the caller, for the error message.
        """
        step, d, Ts = self.step, self.discrete, self.Ts
        if step is None or d is None or Ts is None:
            raise ModelError(f"{what} needs a sampled controller: build it with "
                             "dobsym.controller(..., Ts=...)")
        return step, d, Ts

    def limits_text(self) -> str:
        return f"u_min = {_fmt_limits(self.u_min)}, u_max = {_fmt_limits(self.u_max)}"

    def plant_delay_samples(self) -> int:
        """The design model's input delay h in samples (ModelError if not a whole number)."""
        Ts = self.sampled_parts("plant_delay_samples")[2]
        h = self.model.delay
        d = samples_of(h, Ts)
        if d is None:
            raise ModelError(f"the input delay h = {h:g} of the design model is not a whole "
                             f"number of samples Ts = {Ts:g} ({h / Ts:.6g} samples)")
        return d

    def check_finite(self, what: str) -> None:
        """Raise :class:`DesignError` naming ``what`` when the constants of ``step`` are not all
        finite (belt and braces: the designs refuse non-finite matrices already), read off the
        exact linear maps of ``eta_next`` (from ``step``) and of the unclamped law.

        Parameters
        ----------
        what : str
            The name of the caller, for the error message.
        """
        step, _, _ = self.sampled_parts(what)
        law = self.law
        sizes = self.step_sizes()
        maps = {"eta_next": linear_map(step, sizes)}
        if law is not None:
            maps["u_raw"] = linear_map(law, sizes)
        for out, blocks in maps.items():
            for arg, J in zip(("eta", "y", "u_prev", "ref"), blocks, strict=False):
                if not np.all(np.isfinite(J)):
                    raise DesignError(f"{what}: the controller step has non-finite constants "
                                      f"(d {out} / d {arg} has NaN or Inf entries); the design "
                                      "overflowed: rescale the model or shorten Ts")

    def __getstate__(self) -> dict[str, Any]:
        # pickle (Dask process workers): the fields, without the cached sampled loop
        return {k: v for k, v in self.__dict__.items()
                if k not in ("_sampled_loop", "_boundary_step")}

    def sampled_loop(self) -> SampledLoop:
        """The sampled loop of the design model with this controller's step (limits inactive),
        computed once (see :meth:`_build_sampled_loop`)."""
        cached = self.__dict__.get("_sampled_loop")
        if cached is None:
            cached = self._build_sampled_loop()
            self.__dict__["_sampled_loop"] = cached  # a frozen dataclass: cache by hand
        return cached

    @property
    def spectral_radius(self) -> float:
        """Spectral radius of :meth:`sampled_loop` (< 1: the sampled loop is stable)."""
        return self.sampled_loop().spectral_radius

    def certify(self) -> None:
        """DesignError naming the spectral radius and the slowest mode when the sampled loop of
        the design model is not stable (``controller(..., certify=True)`` calls it)."""
        loop = self.sampled_loop()
        if not loop.stable:
            z = loop.slowest
            raise DesignError(
                f"the sampled loop of the design model with this controller is unstable: "
                f"spectral radius {loop.spectral_radius:.6g} >= 1 (slowest mode z = "
                f"{z.real:.6g}{z.imag:+.6g}j at Ts = {self.Ts:g}); a continuous-time ESO gain "
                "may be too fast for the sample rate: design the ESO in discrete time "
                "(ESO.place(..., Ts=...), ESO.kalman(..., Ts=...), lmi_observer_gain(..., "
                "Ts=...)), lower Ts or retune; certify=False builds it anyway")

    def gain(self) -> np.ndarray | ObserverGain:
        """The observer gain as given: L, or for a discrete ESO an :class:`ObserverGain` that
        carries its Ts and form (so that a controller rebuilt from it is the same)."""
        d = self.discrete
        if d is None or d.method in ("zoh", "foh"):
            return self.L
        return ObserverGain(L=self.L, eigenvalues=np.linalg.eigvals(d.Phi), requested=None,
                            method="given", Ts=d.Ts, form=d.method)

    def observer_text(self) -> tuple[str, str]:
        """(short, long) description of how the ESO is sampled, for generated docs."""
        d = self.sampled_parts("observer_text")[1]
        if d.method in ("zoh", "foh"):
            meth = d.method.upper()
            return f"{meth} hold on y", f"exact {meth} discretization"
        form = "current-estimator" if d.method == "current" else "predictor"
        return (f"discrete-time ESO, {form} form",
                f"discrete-time ESO ({form} form) on the exactly discretized model")

    def _build_sampled_loop(self) -> SampledLoop:
        """The sampled loop of the design model with this controller's step (limits inactive).

        The plant (2.8)/(5.1) is discretized exactly with its input held over each period and
        delayed by h = D Ts + f (0 <= f < Ts): over [t_k, t_k + Ts) it sees u_{k-D-1} until
        t_k + f and u_{k-D} after, ``x_{k+1} = Ad x_k + e^{A (Ts - f)} B_f u_{k-D-1} +
        B_{Ts-f} u_{k-D}`` (B_tau = int_0^tau e^{A s} ds Bu; u_k itself when the lag is 0),
        ``y_k = Cy x_k``, w = 0; the controller is linearized exactly (it is linear before the
        clamp): ``eta_next`` from ``step``, ``u_k`` from ``law``. Its spectral radius
        certifies the loop of the ESO, the law and (for a predictor) the DOBP with the design
        model. A reference input is a feedforward: its filter state and ``ref`` drive the loop
        without being fed back, so they are left out (the certificate of a tracking
        controller is that of the same controller without the reference).
        """
        step, _, Ts = self.sampled_parts("sampled_loop")
        law = self.law
        if law is None:  # pragma: no cover - every sampled controller has a law
            raise ModelError("sampled_loop needs the controller's law")
        model = self.model
        n, ns = model.n, self.loop_state_size
        self.check_finite("sampled_loop")
        Fe, Fy, Fu = (J[:ns] for J in linear_map(step, self.step_sizes())[:3])  # eta_next
        Ge, Gy, Gu = linear_map(law, self.step_sizes())[:3]  # u before the clamp
        Fe, Ge = Fe[:, :ns], Ge[:, :ns]
        Ad, inputs = self._held_plant(Ts)
        with np.errstate(over="ignore", invalid="ignore"):  # checked finite below
            M = self._loop_matrix(n, ns, (Ad, inputs, model.Cy), (Fe, Fy, Fu), (Ge, Gy, Gu))
        check_all_finite("sampled_loop", **{"sampled loop matrix": M})
        eigs = np.linalg.eigvals(M)
        k = int(np.argmax(np.abs(eigs)))
        d = samples_of(model.delay, Ts)
        return SampledLoop(matrix=M, eigenvalues=eigs, spectral_radius=float(np.abs(eigs[k])),
                           slowest=complex(eigs[k]),
                           plant_delay_samples=-1 if d is None else d)

    def _held_plant(self, Ts: float) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
        """``Ad`` and the (lag j, B_j) with x_{k+1} = Ad x_k + sum_j B_j u_{k-j} (see
        :meth:`_build_sampled_loop`)."""
        A, Bu, h = self.model.A, self.model.Bu, self.model.delay
        d = samples_of(h, Ts)
        what = "the sampled plant of sampled_loop"
        if d is not None:
            Ad, Bd = zoh(A, Bu, Ts, what=what)
            return Ad, [(d, Bd)]
        D = int(np.floor(h / Ts))
        f = h - D * Ts
        Ad, B_rest = zoh(A, Bu, Ts - f, what=what)  # e^{A (Ts - f)}, B_{Ts - f}
        Af, B_f = zoh(A, Bu, f, what=what)
        return Ad @ Af, [(D + 1, Ad @ B_f), (D, B_rest)]

    @staticmethod
    def _loop_matrix(n: int, ns: int, plant: tuple, eta_next: tuple,
                     law: tuple) -> np.ndarray:
        """The loop matrix on [x; eta; u_{k-R}; ...; u_{k-1}], R = max(1, the largest lag)."""
        (Ad, inputs, Cy), (Fe, Fy, Fu), (Ge, Gy, Gu) = plant, eta_next, law
        m = inputs[0][1].shape[1]
        R = max(1, max(j for j, _ in inputs))
        r0 = n + ns  # first row of the input register
        size = r0 + R * m
        last = np.zeros((m, R * m))  # picks u_{k-1} = u_prev out of the register
        last[:, (R - 1) * m :] = np.eye(m)
        M = np.zeros((size, size))
        U = np.zeros((m, size))  # u_k as a row block of the loop state
        U[:, :n], U[:, n:r0], U[:, r0:] = Gy @ Cy, Ge, Gu @ last
        M[:n, :n] = Ad
        for j, Bj in inputs:
            if j == 0:
                M[:n] += Bj @ U
            else:  # u_{k-j} sits at register slot R - j (oldest first)
                c = r0 + (R - j) * m
                M[:n, c : c + m] += Bj
        M[n:r0, :n], M[n:r0, n:r0], M[n:r0, r0:] = Fy @ Cy, Fe, Fu @ last
        M[r0 : size - m, r0 + m :] = np.eye((R - 1) * m)  # the register shifts ...
        M[size - m :] = U  # ... and takes u_k
        return M

    def law_roundoff(self, z: np.ndarray, e_z: np.ndarray, eps: float) -> np.ndarray:
        """Round-off bound of u = clamp(K z) given the bound ``e_z`` on z (entrywise, 1-D).

        Parameters
        ----------
        z : ndarray (N, columns of K)
            The vector the gain acts on at each sample of the trace (the ESO estimate, or the
            prediction of a predictor controller).
        e_z : ndarray (columns of K,)
            Entrywise bound on the error of z, over the trace.
        eps : float
            The unit roundoff.

        Returns
        -------
        ndarray (m,)
            Bound on the error of u: the propagated ``e_z``, the rounding of K z and of the
            limits (the clamp is 1-Lipschitz).
        """
        aK = np.abs(self.K)
        du = aK @ e_z + gamma_k(self.K.shape[1] + 2, eps) * (np.abs(z) @ aK.T).max(axis=0)
        for lim in (self.u_min, self.u_max):
            if lim is not None:
                du = du + eps * np.abs(lim)
        return du


def check_controller(controller: object, what: str, *,
                     sampled: bool = True) -> SampledController:
    """``controller`` as a :class:`SampledController` (ArgumentTypeError otherwise); with
    ``sampled``, a ModelError naming ``what`` for a continuous-time controller."""
    ctrl: SampledController = check_instance("controller", controller, SampledController,
                                             what="dobsym Controller or PredictorController")
    if sampled:
        ctrl.sampled_parts(what)
    return ctrl


def _fmt_limits(v: np.ndarray | None) -> str:
    return "none" if v is None else "[" + ", ".join(f"{x:.17g}" for x in v) + "]"


# --- round-off bounds of the steps (Higham, Sec. 3.1) -------------------------------------------


def gamma_k(k: int, eps: float) -> float:
    return k * eps / (1 - k * eps)


def abs_power_sum(Phi: np.ndarray, *, max_terms: int = 1_000_000) -> np.ndarray:
    """sum_{i >= 0} |Phi^i| (entrywise), to relative accuracy 1e-6; inf if Phi is not Schur."""
    rho = float(max(abs(np.linalg.eigvals(Phi))))
    if rho >= 1.0:
        return np.full(Phi.shape, np.inf)
    S = np.eye(Phi.shape[0])
    P = np.eye(Phi.shape[0])
    for _ in range(max_terms):
        P = Phi @ P
        a = np.abs(P)
        S += a
        if a.max() / (1 - rho) <= 1e-6 * S.max():
            break
    return S


def eso_roundoff_bound(d: DiscreteObserver, zeta: np.ndarray, y: np.ndarray, v: np.ndarray,
                       eps: float, *, v_rounded: bool) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    """Round-off of the sampled ESO along a trace: ``(E, d1, eta_hat)``.

    The estimate ``eta_hat = zeta + Gamma_u v + Gamma_2 y`` errs by ``d1`` (per sample) and the
    propagated state by at most ``E``: with e_{k+1} = Phi (e_k + d1_k) + d2_k,
    |e_k| <= sum_i |Phi^i| max_j (|Phi| |d1_j| + |d2_j|). ``v_rounded``: v is an input read
    back from a buffer of the working type (rounded once more).
    """
    l = d.Phi.shape[0]
    m, p = d.Gamma_u.shape[1], d.Gamma_1.shape[1]
    Phi, Gu, G2 = d.Phi, d.Gamma_u, d.Gamma_2
    Gy = d.Gamma_1 - d.Gamma_2
    aPhi, aGu, aG2, aGy = (np.abs(M) for M in (Phi, Gu, G2, Gy))
    eta_hat = zeta + v @ Gu.T + y @ G2.T
    mag1 = np.abs(zeta) + np.abs(v) @ aGu.T + np.abs(y) @ aG2.T
    d1 = gamma_k(1 + m + p + 2, eps) * mag1  # (N, l)
    if v_rounded:
        d1 = d1 + np.abs(v) @ aGu.T * eps
    d2 = gamma_k(l + p + 2, eps) * (np.abs(eta_hat) @ aPhi.T + np.abs(y) @ aGy.T)
    E = abs_power_sum(Phi) @ (d1 @ aPhi.T + d2).max(axis=0)
    return E, d1, eta_hat


def reference_roundoff(ref_in: ReferenceInput, K: np.ndarray, eta_hat: np.ndarray,
                       zf: np.ndarray, ref: np.ndarray,
                       eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Round-off of the reference path along a trace: ``(du, E_f)``, the extra bound on u
    (the feedforward ``Kr rho_r`` and the longer sum ``K eta_hat + Kr rho_r``) and the bound on
    the filter state (``zf_{k+1} = A zf + B ref`` propagated as the ESO's; with ``rho_r = C zf
    + D ref``), the inputs rounded once to the working type."""
    Kr = np.abs(ref_in.Kr)
    f = ref_in.filter
    nr = ref.shape[1]
    if f is None:
        rho, e_rho, Ef = ref, eps * np.abs(ref).max(axis=0), np.zeros(0)
    else:
        aA, aB, aC, aD = (np.abs(M) for M in (f.A, f.B, f.C, f.D))
        nf = f.A.shape[0]
        d2 = gamma_k(nf + nr + 2, eps) * (np.abs(zf) @ aA.T + np.abs(ref) @ aB.T) \
            + eps * (np.abs(ref) @ aB.T)
        Ef = abs_power_sum(f.A) @ d2.max(axis=0)
        rho = zf @ f.C.T + ref @ f.D.T
        e_rho = aC @ Ef + (gamma_k(nf + nr + 2, eps) * (np.abs(zf) @ aC.T + np.abs(ref) @ aD.T)
                           + eps * np.abs(ref) @ aD.T).max(axis=0)
    n_sum = K.shape[1] + Kr.shape[1] + 2
    du = Kr @ e_rho + gamma_k(n_sum, eps) * (np.abs(rho) @ Kr.T
                                             + np.abs(eta_hat) @ np.abs(K).T).max(axis=0)
    return du, Ef
