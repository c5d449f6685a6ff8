"""ESO + DOBC controllers (3.17) as CasADi Functions: the object simulated and shipped as C.

All signals are in the design model's coordinates (deviations from the operating point).
Every sampled controller implements one interface, :class:`SampledController`:

    step: (eta[ns], y[p], u_prev[m]) -> (eta_next[ns], u[m])

where ``eta`` is the carried state (``ns = state_size``), ``y`` the sample y_k and ``u_prev``
the input issued at the previous sample. The step forms the estimate eta_hat_k, computes
u_k = clamp(law, u_min, u_max) and propagates the observer. ``estimate`` and ``law`` expose the
estimate and the unclamped law formed inside ``step``; ``sampled_loop()`` certifies the sampled
loop with the design model; ``describe()`` is the text of the generated C's documentation.

Two kinds implement it:

* :func:`controller` — the ESO (3.17a) with the DOBC law (3.17b), u = K eta_hat. With
  ``Ts=None`` it is a continuous-time controller instead (``rhs`` and ``output``, for
  integration together with the plant; not a sampled controller);
* :func:`predictor_controller` — for an input-delay model (Sec. 5.3-5.4): the ESO (5.14a) fed
  u(t - h), the DOBP prediction (5.14b)/(5.16) and the FSA law (5.19); its carried state also
  holds the d = h / Ts past inputs (see :class:`PredictorController`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._linalg import expm
from .._validation import (
    as_array,
    as_matrix,
    as_vector,
    check_choice,
    check_instance,
    check_positive,
)
from ..errors import ModelError, OptionError
from ..feedback import DOBC, ReferenceFilter
from ..model import DisturbedModel
from ..observer import ESO, DiscreteObserver, ObserverGain, check_gain
from ..predictor import DOBP
from ._base import (
    Description,
    SampledController,
    SampledLoop,
    clamp,
    eso_roundoff_bound,
    gamma_k,
    limits,
    reference_roundoff,
)
from ._io import (
    OperatingPoint,
    ReferenceInput,
    check_rate_limit,
    limit_rate,
    operating_point,
    reference_input,
)
from ._predictor_step import _check_same_model, _predictor_functions

__all__ = ["Controller", "Description", "PredictorController", "SampledController",
           "SampledLoop", "controller", "predictor_controller"]


@dataclass(frozen=True, eq=False)
class Controller(SampledController):
    """A high-order ESO-based controller (3.17): observer gain L and feedback gain K.

    Attributes
    ----------
    design : DOBC or None
        The DOBC whose gain ``K = [Kx, Kv Phi]`` is used (None when K was given directly).
    eso : ESO
    L : ndarray (l, p)
    K : ndarray (m, l)
    Ts : float or None
        Sample time; None for a continuous-time controller.
    method : str
        ``"zoh"`` or ``"foh"`` hold on the measurements (sampled controllers).
    u_min, u_max : ndarray (m,) or None
        Actuator limits (model coordinates); u is clamped and the clamped value fed back.
    discrete : DiscreteObserver or None
    step : casadi.Function or None
        ``(eta, y, u_prev) -> (eta_next, u)`` (sampled controllers).
    estimate : casadi.Function or None
        ``(eta, y, u_prev) -> eta_hat``: the estimate [x_hat; w_hat_r] formed inside ``step``.
    law : casadi.Function or None
        ``(eta, y, u_prev) -> u_raw``: K eta_hat before the limits.
    rhs : casadi.Function
        ``(eta_hat, y, u) -> eta_hat_dot`` of (3.17a) (continuous observer).
    output : casadi.Function
        ``(eta_hat) -> u``, the clamped law (3.17b).
    rate_limit, reference, operating_point
        See :func:`controller` (``rate_limit=``, ``reference=``, ``x_op=`` ...).
    """

    design: DOBC | None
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
    rhs: ca.Function
    output: ca.Function
    delay_samples: int = 0  # no input buffer: this controller compensates no delay
    rate_limit: np.ndarray | None = None
    reference: ReferenceInput | None = None
    operating_point: OperatingPoint | None = None

    def initial_state(
        self,
        eta_hat0: ArrayLike | None = None,
        *,
        u_prev: ArrayLike | None = None,
        y0: ArrayLike | None = None,
        ref0: ArrayLike | None = None,
    ) -> np.ndarray:
        """Carried state ``eta`` such that ``step`` forms the estimate ``eta_hat0`` at k = 0.

        ``u_prev`` is the input applied before t = 0 (zero by default) and ``y0`` the first
        sample (needed by the FOH realisation; zero by default), all in model coordinates.
        With a reference filter (``reference=`` a :class:`~dobsym.ReferenceFilter`) the
        filter state follows, at rest on the constant reference ``ref0`` (n_rho; zero by
        default).

        Parameters
        ----------
        eta_hat0 : array_like (l,), optional
            The ESO estimate [x_hat; w_hat_r] at k = 0 (default zero).
        u_prev : array_like (m,), optional
            The input applied before t = 0 (default zero).
        y0 : array_like (p,), optional
            The first sample (FOH realisation; default zero).
        ref0 : array_like (n_rho,), optional
            The constant reference the filter state rests on (default zero); refused
            (ModelError) for a controller without a reference input.

        Returns
        -------
        ndarray (state_size,)
            The carried state; ``eta_hat0`` itself for a continuous-time controller.
        """
        l, m, p = self.eso.l, self.eso.m, self.eso.p
        e0 = np.zeros(l) if eta_hat0 is None else as_vector("eta_hat0", eta_hat0, size=l)
        if self.discrete is None:
            return e0
        u0 = np.zeros(m) if u_prev is None else as_vector("u_prev", u_prev, size=m)
        yv = np.zeros(p) if y0 is None else as_vector("y0", y0, size=p)
        d = self.discrete
        eta = e0 - d.Gamma_u @ u0 - d.Gamma_2 @ yv
        ref = self.reference
        if ref is None:
            if ref0 is not None:
                raise ModelError("ref0 needs a controller with a reference input")
            return eta
        rho = np.zeros(ref.channels) if ref0 is None else as_vector("ref0", ref0,
                                                                     size=ref.channels)
        return np.concatenate([eta, ref.rest_state(rho)])

    def describe(self) -> Description:
        """The step in words, for the generated C's header and README."""
        d = self.sampled_parts("describe")[1]
        r, Ts = self.eso.r, f"{d.Ts:.17g}"
        hold, disc = self.observer_text()
        return Description(
            title="ESO + DOBC controller",
            summary=(
                f"Controller: high-order ESO (3.17a) with r = {r}, sampled at Ts = {Ts} "
                f"({hold}),",
                "and the DOBC law u = clamp(K eta_hat, u_min, u_max) (3.17b), K = [Kx, Kv Phi] "
                "(Thm 3.3.1).",
            ),
            steps=(
                "1. estimate  `eta_hat = eta + Gamma_u u_prev + Gamma_2 y_k`  (high-order ESO "
                "(3.17a),",
                f"   {disc}; `eta_hat = [x_hat; w_hat; w_hat'; ...]`, "
                f"r = {r}),",
                "2. control   `u_k = clamp(K eta_hat, u_min, u_max)`  (DOBC law (3.17b), "
                "`K = [Kx, Kv Phi]`),",
                f"   limits: {self.limits_text()},",
                "3. propagate `eta = Phi eta_hat + (Gamma_1 - Gamma_2) y_k`, remember "
                "`u_prev = u_k`.",
            ),
            state="size of the carried observer state eta (l = n + (r+1) q)",
        )

    def with_gain(self, K: ArrayLike) -> Controller:
        """The same controller (observer, sampling, limits) with the feedback gain ``K``.

        Parameters
        ----------
        K : array_like (m, l)
            The new gain on the ESO estimate (as ``design`` of :func:`controller`). A bare K
            carries no reference gains: the reference input is dropped.
        """
        op = self.operating_point  # a bare K has no Kr: the reference input is dropped
        return controller(K, self.eso, self.gain(), Ts=self.Ts, method=self.method,
                          u_min=self.u_min, u_max=self.u_max, certify=False,
                          rate_limit=self.rate_limit,
                          x_op=None if op is None else op.x_op,
                          u_op=None if op is None else op.u_op,
                          y_op=None if op is None else op.y_op)

    def roundoff_bound(self, eta: np.ndarray, y: np.ndarray, u_prev: np.ndarray, eps: float,
                       ref: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """First-order round-off bound of the step along a trace (see
        :func:`dobsym.roundoff_bound`): the ESO estimate, the law and the propagation; with a
        reference input (``ref``, the trace's reference arguments) the feedforward and the
        filter; with rate limits the rounding of ``u_prev +- rate Ts``.

        Parameters
        ----------
        eta : ndarray (N, state_size)
            The carried state fed to the step at each sample of the trace.
        y : ndarray (N, p)
            The samples of the trace.
        u_prev : ndarray (N, m)
            The previous input fed to the step at each sample.
        eps : float
            The unit roundoff of the arithmetic.
        ref : ndarray (N, reference_size), optional
            The step's reference argument at each sample (required with a reference input).

        Returns
        -------
        bound_u : ndarray (m,)
        bound_eta : ndarray (state_size,)
            Entrywise bounds over every sample of the trace.
        """
        d = self.sampled_parts("roundoff_bound")[1]
        l = self.eso.l
        E, d1, eta_hat = eso_roundoff_bound(d, eta[:, :l], y, u_prev, eps, v_rounded=False)
        du = self.law_roundoff(eta_hat, E + d1.max(axis=0), eps)
        if self.rate_limit is not None:
            du = du + 2 * eps * (np.abs(u_prev).max(axis=0) + self.rate_limit * d.Ts)
        if self.reference is None:
            return du, E
        if ref is None:
            raise ModelError("roundoff_bound: the trace's reference arguments are needed")
        du_r, Ef = reference_roundoff(self.reference, self.K, eta_hat, eta[:, l:], ref, eps)
        return du + du_r, np.concatenate([E, Ef])


def controller(
    design: DOBC | ArrayLike,
    eso: ESO,
    L: ArrayLike,
    *,
    Ts: float | None = None,
    method: str | None = None,
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
    certify: bool = True,
    reference: str | ReferenceFilter | None = None,
    rate_limit: ArrayLike | None = None,
    x_op: ArrayLike | None = None,
    u_op: ArrayLike | None = None,
    y_op: ArrayLike | None = None,
    ref_op: ArrayLike | None = None,
) -> Controller:
    """Combine the ESO (3.17a) with gain ``L`` and the DOBC law (3.17b) into one controller.

    Parameters
    ----------
    design : DOBC or array_like (m, l)
        A :class:`DOBC` with ``design.r == eso.r`` (its ``K = [Kx, Kv Phi]`` is used), or the
        gain K itself.
    eso : ESO
    L : array_like (l, p) or ObserverGain
        Observer gain: continuous (discretized exactly at ``Ts``), or a discrete ESO gain
        (``ESO.place(..., Ts=)``, ``ESO.kalman(..., Ts=)``, ``lmi_observer_gain(..., Ts=)``),
        which brings its own Ts and form.
    Ts : float, optional
        Sample time of a sampled-data controller; None for continuous time. Taken from a
        discrete gain ``L`` or a sampled-data ``design`` when omitted (all given must agree).
    method : {"zoh", "foh"}, optional
        Hold assumed on the measurements between samples for a continuous gain (default
        ``"zoh"``; u is always held, ZOH). For a discrete gain, its form (``"current"`` or
        ``"predictor"``), which ``method`` may only repeat.
    u_min, u_max : array_like (m,), optional
        Actuator limits in model coordinates. The law is clamped and the observer is fed the
        clamped (applied) input.
    certify : bool
        A sampled controller certifies the sampled loop of the design model (plant with its
        input held, observer, law; limits inactive): :class:`~dobsym.DesignError` naming the
        spectral radius and the slowest mode when it is >= 1. ``False`` is the experts'
        opt-out (the radius stays available as ``spectral_radius``).
    reference : {"derivatives"} or ReferenceFilter, optional
        A reference input for a tracking design (``dobc(..., reference=)``, its ``Kr``):
        ``step`` becomes ``(eta, y, u_prev, ref) -> (eta_next, u)`` with ``ref`` the stacked
        ``[rho; ...; rho^(r)]`` ("derivatives") or the sample rho_k, filtered by the given
        :func:`~dobsym.reference_filter` (order r, the controller's Ts) whose state ``eta``
        then carries (:mod:`dobsym._controller_io`). None: no reference (rho = 0).
    rate_limit : float or array_like (m,), optional
        Largest rate of change of each input, in units of u per time unit of the model
        (e.g. V/s): |u_k - u_{k-1}| <= rate_limit Ts, applied inside ``step`` before the
        magnitude limits (which always hold). Sampled controllers only.
    x_op, u_op, y_op, ref_op : array_like, optional
        The operating point (absolute units) of the design model: ``boundary_step()``, the
        generated C and ``runtime()`` take absolute y, u_prev and ref and return absolute u
        (``step`` keeps model coordinates). Defaults: zero, ``y_op = Cy x_op``, ``ref_op``
        with ``Sr ref_op = Cz x_op`` (least squares).

    Raises
    ------
    ModelError
        Gains of the wrong shape, a DOBC that does not match the ESO, bad limits.
    OptionError
        A bad ``method``, or Ts / method that contradict the gain's or the design's.
    DesignError
        An unstable sampled loop (with ``certify``), non-finite designed matrices.

    See Also
    --------
    dobc : The DOBC design whose gain K = [Kx, Kv Phi] the law uses.
    ESO : The high-order ESO and its gain designs.
    simulate : The controller in closed loop with a plant.
    generate_c : The controller's step as deployable C.
    """
    check_instance("eso", eso, ESO)
    l, m, p = eso.l, eso.m, eso.p
    if isinstance(design, DOBC):
        if design.r != eso.r or design.model.n != eso.n or design.model.q != eso.q:
            raise ModelError(
                f"the DOBC (r = {design.r}, n = {design.model.n}, q = {design.model.q}) does "
                f"not match the ESO (r = {eso.r}, n = {eso.n}, q = {eso.q})"
            )
        K = np.array(design.K)
        dob = design
    else:
        K = as_matrix("K", design, rows=m, cols=l, rows_label=f"m = {m}",
                      cols_label=f"l = {l}", vector="row")
        dob = None
    L_ = check_gain(eso, L)
    T, meth = _sampling(dob.Ts if dob is not None else None, L, Ts, method)
    lo, hi = limits(u_min, u_max, m)
    ref = reference_input(dob, reference, eso.r, T)
    rate = check_rate_limit(rate_limit, m, T)
    op = operating_point(eso.model, ref, None if dob is None else dob.Sr, x_op, u_op, y_op,
                         ref_op)
    eta = ca.SX.sym("eta", l)
    output = ca.Function("dobc_output", [eta], [clamp(ca.mtimes(ca.DM(K), eta), lo, hi)],
                         ["eta_hat"], ["u"])
    disc = step = estimate = law = None
    if T is not None:
        disc = eso.discretize(L if isinstance(L, ObserverGain) else L_, T, method=meth)
        obs = disc.step_function()
        y = ca.SX.sym("y", p)
        u_prev = ca.SX.sym("u_prev", m)
        eta_s = ca.SX.sym("eta", l + (0 if ref is None else ref.state_size))
        eta_next, eta_hat = obs(eta_s[:l], y, u_prev)
        u_raw = ca.mtimes(ca.DM(K), eta_hat)
        args, names = [eta_s, y, u_prev], ["eta", "y", "u_prev"]
        if ref is not None:  # the feedforward sum Kr[i] rho^(i); the filter state after eta
            r_in, zf = ca.SX.sym("ref", ref.size), eta_s[l:]
            u_raw = u_raw + ca.mtimes(ca.DM(ref.Kr), ref.stacked(zf, r_in))
            eta_next = ca.vertcat(eta_next, ref.filter_next(zf, r_in))
            args, names = [*args, r_in], [*names, "ref"]
        u_k = clamp(limit_rate(u_raw, u_prev, rate, T), lo, hi)
        step = ca.Function("dobc_step", args, [eta_next, u_k], names, ["eta_next", "u"])
        estimate = ca.Function("dobc_estimate", args, [eta_hat], names, ["eta_hat"])
        law = ca.Function("dobc_law", args, [u_raw], names, ["u_raw"])
    for a in (K, L_):
        a.flags.writeable = False
    ctrl = Controller(
        design=dob, eso=eso, L=L_, K=K, Ts=T, method=meth, u_min=lo, u_max=hi,
        discrete=disc, step=step, estimate=estimate, law=law, rhs=eso.rhs_function(L_),
        output=output, rate_limit=rate, reference=ref, operating_point=op,
    )
    if T is not None and certify:
        ctrl.certify()
    return ctrl


def _sampling(design_Ts: float | None, L: object, Ts: float | None,
              method: str | None) -> tuple[float | None, str]:
    """The controller's sample time and observer method: Ts given, or the one a sampled-data
    design or a discrete ESO gain was made for (all given must agree); the method is the
    gain's form for a discrete gain, else ``"zoh"``/``"foh"``."""
    gain_Ts = L.Ts if isinstance(L, ObserverGain) else None
    T = None if Ts is None else check_positive("Ts", Ts)
    for what, v in (("the sampled-data design (design.Ts)", design_Ts),
                    ("the discrete ESO gain (L.Ts)", gain_Ts)):
        if v is None:
            continue
        if T is not None and abs(v - T) > 1e-12 * T:
            raise OptionError(f"Ts = {T:g} differs from the sample time {v:g} of {what}")
        T = v
    if isinstance(L, ObserverGain) and L.form is not None:
        if method is not None and method != L.form:
            raise OptionError(f"method = {method!r} differs from the form {L.form!r} the "
                              "discrete ESO gain was designed for")
        return T, L.form
    return T, check_choice("method", "zoh" if method is None else method, ("zoh", "foh"))


# --- DOBP-based sampled controller for input-delay models (Sec. 5.3-5.4) -----------------------


@dataclass(frozen=True, eq=False)
class PredictorController(SampledController):
    """A sampled ESO + DOBP controller for the input-delay model (5.1) (thesis Sec. 5.3-5.4).

    Every sample t_k it forms the ESO estimate eta_hat_k of (5.14a), fed the delayed input
    u(t - h), predicts x_hat(t_k + Dt) = Psi(Dt) eta_hat_k + Gamma_u u_{0-N} (5.14b)/(5.16) and
    applies u_k = clamp(K z_k, u_min, u_max) with z_k = x_hat(t_k + Dt) (the FSA law (5.19)) or,
    when K has l columns, z_k = [x_hat(t_k + Dt); w_hat_r(t_k + Dt)] with the disturbance
    estimate carried Dt ahead by the ESO's own model (3.18), w_hat_r(t + Dt) =
    e^{Upsilon Dt} w_hat_r(t) (a disturbance feedforward).

    ``step`` is ``(eta[ns], y[p], u_prev[m]) -> (eta_next[ns], u[m])`` with ``u_prev`` the
    command u_{k-1} issued at the previous sample and the carried state (``ns = state_size``)

        eta = [zeta (l); u_{k-1-d}; u_{k-d}; ...; u_{k-2}]      (d = h / Ts inputs of m),

    i.e. ``eta[:l]`` is the causal ESO state zeta of :class:`dobsym.observer.DiscreteObserver`
    and ``eta[l + j m + i]`` is input i of u_{k-1-d+j} (time-major, oldest first). The window
    u_{k-1-d}, ..., u_{k-1} gives the observer its input over the last period, u_{k-1-d} (the
    input the plant saw then), and the prediction its inputs on [t_k, t_k + Dt], u_{k-d}, ...,
    u_{k-d+N-1} (N = Dt / Ts <= d). The next buffer drops u_{k-1-d} and appends u_prev.

    Attributes
    ----------
    predictor : DOBP
    eso : ESO
    L : ndarray (l, p)
    K : ndarray (m, n) or (m, l)
    Ts : float
    method : str
        ``"zoh"`` or ``"foh"`` hold on the measurements.
    u_min, u_max : ndarray (m,) or None
    delay_samples : int
        d = h / Ts.
    horizon_samples : int
        N = Dt / Ts.
    discrete : DiscreteObserver
        The sampled ESO (5.14a).
    step : casadi.Function
        ``dobp_step: (eta, y, u_prev) -> (eta_next, u)``.
    estimate : casadi.Function
        ``(eta, y, u_prev) -> eta_hat``: the ESO estimate formed inside ``step``.
    predict : casadi.Function
        ``(eta, y, u_prev) -> x_pred``: x_hat(t_k + Dt) formed inside ``step``.
    law : casadi.Function
        ``(eta, y, u_prev) -> u_raw``: K z_k before the limits.
    """

    predictor: DOBP
    eso: ESO
    L: np.ndarray
    K: np.ndarray
    Ts: float
    method: str
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    delay_samples: int
    horizon_samples: int
    discrete: DiscreteObserver
    step: ca.Function
    estimate: ca.Function
    predict: ca.Function
    law: ca.Function
    rate_limit: np.ndarray | None = None
    operating_point: OperatingPoint | None = None

    @property
    def model(self) -> DisturbedModel:
        """The input-delay model (5.1) of the predictor (its ``delay`` is h)."""
        return self.predictor.model

    def initial_state(
        self,
        eta_hat0: ArrayLike | None = None,
        *,
        u_prev: ArrayLike | None = None,
        y0: ArrayLike | None = None,
        u_history: ArrayLike | None = None,
    ) -> np.ndarray:
        """Carried state ``eta`` such that ``step`` forms the estimate ``eta_hat0`` at k = 0.

        The inputs before t = 0 are ``u_history`` ((d + 1, m), rows u_{-1-d}, ..., u_{-1},
        oldest first) or, by default, ``u_prev`` (zero by default) held since t = -(d + 1) Ts.
        The first step must be given ``u_prev = u_{-1}`` (the last row). ``y0`` is the first
        sample (needed by the FOH realisation; zero by default).

        Parameters
        ----------
        eta_hat0 : array_like (l,), optional
            The ESO estimate [x_hat; w_hat_r] at k = 0 (default zero).
        u_prev : array_like (m,), optional
            The input held before t = 0 (default zero); not together with ``u_history``.
        y0 : array_like (p,), optional
            The first sample (FOH realisation; default zero).
        u_history : array_like (d + 1, m), optional
            The inputs u_{-1-d}, ..., u_{-1} before t = 0, oldest first.

        Returns
        -------
        ndarray (state_size,)
            The ESO part followed by the input buffer (l + d m).
        """
        l, m, p, d = self.eso.l, self.eso.m, self.eso.p, self.delay_samples
        e0 = np.zeros(l) if eta_hat0 is None else as_vector("eta_hat0", eta_hat0, size=l)
        if u_history is not None:
            if u_prev is not None:
                raise ModelError("give either u_prev or u_history, not both")
            hist = as_matrix("u_history", as_array("u_history", u_history).reshape(-1, m)
                             if np.ndim(u_history) == 1 and m == 1 else u_history,
                             rows=d + 1, cols=m, rows_label=f"d + 1 = {d + 1}",
                             cols_label=f"m = {m}")
        else:
            u0 = np.zeros(m) if u_prev is None else as_vector("u_prev", u_prev, size=m)
            hist = np.tile(u0, (d + 1, 1))
        yv = np.zeros(p) if y0 is None else as_vector("y0", y0, size=p)
        dd = self.discrete
        zeta = e0 - dd.Gamma_u @ hist[0] - dd.Gamma_2 @ yv
        return np.concatenate([zeta, hist[:d].reshape(-1)])

    @property
    def _z_text(self) -> str:
        return ("x_hat(t_k + Dt)" if self.K.shape[1] == self.eso.n
                else "[x_hat; w_hat_r](t_k + Dt)")

    def describe(self) -> Description:
        """The step in words, for the generated C's header and README."""
        d = self.discrete
        r, Ts = self.eso.r, f"{d.Ts:.17g}"
        hold, disc = self.observer_text()
        dl, N, l, m = self.delay_samples, self.horizon_samples, self.eso.l, self.eso.m
        h, Dt = f"{self.predictor.delay:.17g}", f"{self.predictor.horizon:.17g}"
        z = self._z_text
        return Description(
            title="ESO + DOBP predictor-based controller",
            summary=(
                f"Controller for an input delay h = {h} ({dl} samples): high-order ESO (5.14a)",
                f"with r = {r}, fed u(t - h), sampled at Ts = {Ts} ({hold}); the DOBP",
                "prediction (5.14b)/(5.16) x_hat(t_k + Dt) = Psi(Dt) eta_hat + sum_j Gamma_u,j",
                f"u_(k-d+j), Dt = {Dt} ({N} samples, Thm 5.2.1), and the law",
                f"u = clamp(K {z}, u_min, u_max) (5.19).",
                f"Carried state eta = [zeta ({l}); u_(k-1-d), ..., u_(k-2) ({dl} x {m}, oldest",
                "first)]: the causal ESO state, then the past inputs the delay still holds.",
            ),
            steps=(
                "1. estimate  `eta_hat = zeta + Gamma_u u_(k-1-d) + Gamma_2 y_k`  (high-order "
                "ESO (5.14a)",
                f"   fed the delayed input; {disc}; "
                f"`eta_hat = [x_hat; w_hat; w_hat'; ...]`, r = {r}),",
                "2. predict   `x_hat(t_k + Dt) = Psi(Dt) eta_hat + sum_j Gamma_u,j u_(k-d+j)`, "
                f"j = 0..{N - 1}",
                f"   (DOBP (5.14b)/(5.16), Dt = {Dt}, input delay h = {h} = {dl} samples),",
                f"3. control   `u_k = clamp(K {z}, u_min, u_max)`  (FSA law (5.19)),",
                f"   limits: {self.limits_text()},",
                "4. propagate `zeta = Phi eta_hat + (Gamma_1 - Gamma_2) y_k`, shift the input "
                "buffer",
                "   (drop u_(k-1-d), append u_prev), remember `u_prev = u_k`.",
                "",
                f"The carried state is `eta = [zeta ({l}); u_(k-1-d), ..., u_(k-2)]` ({dl} "
                f"inputs of {m},",
                "oldest first): `Controller.initial_state(eta_hat0, u_history=...)` builds it.",
            ),
            state=(f"size of the carried state eta: ESO state (l = {l}) + {dl} past inputs of "
                   f"{m} (h / Ts)"),
            headline=(f"DOBP (Thm 5.2.1): Dt = h = {self.predictor.horizon:g} ({dl} samples), "
                      f"law {self._law_name!r}: u = {_fmt(self.K)} on the prediction"),
            notes=self._report_notes(),
            facts={"predictor": self._facts()},
        )

    @property
    def _law_name(self) -> str:
        return "state" if self.K.shape[1] == self.eso.n else "dobc"

    def _facts(self) -> dict[str, object]:
        P = self.predictor
        return {"reference": "Thm 5.2.1; ESO (5.14a), DOBP (5.14b)/(5.16), law on the prediction",
                "delay": P.delay, "horizon": P.horizon, "delay_samples": self.delay_samples,
                "horizon_samples": self.horizon_samples, "law": self._law_name, "K": self.K,
                "Psi": P.Psi, "mu": P.mu, "state_size": self.state_size,
                "closed_loop": "delayed design model (5.1), exact ZOH of u, shift register of "
                               "d inputs; state [x; eta; u_(k-d) .. u_(k-1)]"}

    def _report_notes(self) -> tuple[str, ...]:
        P = self.predictor
        law = ("u_k = [Kx, Kv Phi] [x_hat; w_hat_r](t_k + Dt): the DOBC gain of Thm 3.3.1 on "
               "the prediction, the disturbance estimate carried Dt ahead by the ESO model "
               "(3.18)" if self._law_name == "dobc" else
               "u_k = Kx x_hat(t_k + Dt): state feedback on the prediction (FSA form, 5.19)")
        return (
            "## Predictor (Thm 5.2.1)",
            "",
            f"Input delay h = {P.delay:g} ({self.delay_samples} samples of Ts = {self.Ts:g}); "
            f"DOBP (5.14b)/(5.16) with horizon Dt = {'h = ' * (P.horizon == P.delay)}"
            f"{P.horizon:g}; the ESO (5.14a) is fed u(t - h).",
            f"Law (`design.law = \"{self._law_name}\"`): {law}; applied gain K = "
            f"{_fmt(self.K)}.",
            f"Psi(Dt) = [Phi(Dt), Gamma_w(Dt)] = {_fmt(P.Psi)}; mu of (5.13) = {P.mu:.6g}.",
            "The spectral radius under Certificates is that of the sampled loop of the delayed "
            "design model (5.1) (exact ZOH of u, the delay as a shift register of the plant's "
            "own) with this controller step (limits inactive): `controller.sampled_loop()`.",
            "",
        )

    def with_gain(self, K: ArrayLike) -> PredictorController:
        """The same controller (ESO, DOBP, sampling, limits) with the feedback gain ``K``.

        Parameters
        ----------
        K : array_like (m, n) or (m, l)
            The new gain on the prediction, as for :func:`predictor_controller`.
        """
        op = self.operating_point
        return predictor_controller(self.predictor, self.eso, self.gain(), K, Ts=self.Ts,
                                    method=self.method, u_min=self.u_min, u_max=self.u_max,
                                    certify=False, rate_limit=self.rate_limit,
                                    x_op=None if op is None else op.x_op,
                                    u_op=None if op is None else op.u_op,
                                    y_op=None if op is None else op.y_op)

    def roundoff_bound(self, eta: np.ndarray, y: np.ndarray, u_prev: np.ndarray,
                       eps: float) -> tuple[np.ndarray, np.ndarray]:
        """First-order round-off bound of the ESO + DOBP step along a trace (see
        :func:`dobsym.roundoff_bound`).

        The ESO part as for :class:`Controller` with the delayed input v_k = u_{k-1-d} in place
        of u_prev; the input buffer only copies (rounded) inputs; the prediction
        x_pred = Psi eta_hat + sum_j G_j u_j is a sum of l + N m products, to which the
        propagated estimate error adds |Psi| |e_hat|, and u = clamp(K z) one more sum.

        Parameters
        ----------
        eta : ndarray (N, state_size)
            The carried state (ESO part and input buffer) fed to the step at each sample.
        y : ndarray (N, p)
            The samples of the trace.
        u_prev : ndarray (N, m)
            The previous input fed to the step at each sample.
        eps : float
            The unit roundoff of the arithmetic.

        Returns
        -------
        bound_u : ndarray (m,)
        bound_eta : ndarray (state_size,)
            Entrywise bounds over every sample of the trace.
        """
        P, N, Ts = self.predictor, self.horizon_samples, self.Ts
        l, m, n, D = self.eso.l, self.eso.m, self.eso.n, self.delay_samples
        window = np.concatenate([eta[:, l:].reshape(-1, D, m), u_prev[:, None, :]],
                                axis=1)  # (T, d + 1, m): u_{k-1-d}, ..., u_{k-1}
        E, d1, eta_hat = eso_roundoff_bound(self.discrete, eta[:, :l], y, window[:, 0], eps,
                                            v_rounded=True)
        e_hat = E + d1.max(axis=0)  # bound on the error of eta_hat (l,)
        aPsi = np.abs(P.Psi)
        G = P.input_gains(Ts)  # (N, n, m)
        aG = np.abs(G)
        U = window[:, 1 : N + 1]  # (T, N, m)
        mag_x = np.abs(eta_hat) @ aPsi.T + np.einsum("jnm,tjm->tn", aG, np.abs(U))
        e_x = aPsi @ e_hat + gamma_k(l + N * m + 2, eps) * mag_x.max(axis=0) \
            + eps * np.einsum("jnm,jm->n", aG, np.abs(U).max(axis=0))
        x_pred = eta_hat @ P.Psi.T + np.einsum("jnm,tjm->tn", G, U)
        if self.K.shape[1] == n:
            e_z, z = e_x, x_pred
        else:
            ahead = expm(self.eso.A[n:, n:] * P.horizon, what="e^{Upsilon Dt}")
            e_z = np.concatenate([e_x, np.abs(ahead) @ e_hat[n:]
                                  + gamma_k(l - n + 2, eps) * (np.abs(eta_hat[:, n:])
                                                               @ np.abs(ahead).T).max(axis=0)])
            z = np.hstack([x_pred, eta_hat[:, n:] @ ahead.T])
        du = self.law_roundoff(z, e_z, eps)
        be_buf = np.tile(eps * np.abs(u_prev).max(axis=0), D)
        return du, np.concatenate([E, be_buf])


def predictor_controller(
    predictor: DOBP,
    eso: ESO,
    L: ArrayLike,
    K: ArrayLike,
    *,
    Ts: float | None = None,
    method: str | None = None,
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
    certify: bool = True,
    rate_limit: ArrayLike | None = None,
    x_op: ArrayLike | None = None,
    u_op: ArrayLike | None = None,
    y_op: ArrayLike | None = None,
) -> PredictorController:
    """Sampled ESO (5.14a) + DOBP (5.14b)/(5.16) + FSA law (5.19) for an input-delay model.

    Parameters
    ----------
    predictor : DOBP
        The DOBP of Thm 5.2.1 (:func:`dobsym.dobp`) for the model (5.1) and horizon Dt;
        ``predictor.r`` must equal ``eso.r``.
    eso : ESO
        The high-order ESO of the same model.
    L : array_like (l, p) or ObserverGain
        Observer gain (e.g. :data:`dobsym.examples.delayed_oscillator_study.SEC54_L`).
    K : array_like (m, n) or (m, l)
        Feedback on x_hat(t + Dt) (FSA, 5.19: ``-[[45, 18]]`` in Sec. 5.4), or [Kx, Kw] on
        [x_hat(t + Dt); w_hat_r(t + Dt)] (a disturbance feedforward, see
        :class:`PredictorController`).
    Ts : float, optional
        Sample time (taken from a discrete ESO gain ``L`` when omitted); the input delay h
        and the horizon Dt must be whole numbers of samples, with Dt <= h (Dt > h would need
        planned inputs, footnote 1 of Thm 5.2.1). With a discrete ESO gain (the sampled DOBP)
        the prediction (5.16) on the sample grid is exact: Psi(Dt) = first n rows of
        Phi_a^N and the held inputs' integrals, fed the discrete ESO's estimate.
    method : {"zoh", "foh"}, optional
        Hold assumed on the measurements between samples for a continuous gain (default
        ``"zoh"``; u is held, ZOH); for a discrete gain its form.
    certify : bool
        Refuse (DesignError, naming the radius) a controller whose sampled loop with the
        delayed design model is unstable; False builds it anyway.
    u_min, u_max : array_like (m,), optional
        Actuator limits; the law is clamped and the clamped command enters the buffer.
    rate_limit, x_op, u_op, y_op : array_like, optional
        Rate limits and the operating point (absolute units of ``boundary_step``, the C and
        ``runtime()``), as for :func:`controller`.

    Returns
    -------
    PredictorController

    Raises
    ------
    ModelError
        Dt or h not a whole number of samples ("inconsistent delay"), Dt > h, gains of the
        wrong shape, a DOBP that does not match the ESO.
    OptionError
        A bad ``method``.

    See Also
    --------
    dobp : The DOBP of Thm 5.2.1 the controller predicts with.
    dobp_observer_gain : An ESO gain for the DOBP (Sec. 5.3).
    controller : The ESO + DOBC controller without an input delay.
    simulate : The controller in closed loop with a plant.
    """
    check_instance("predictor", predictor, DOBP)
    check_instance("eso", eso, ESO)
    _check_same_model(predictor, eso)
    l, m, n = eso.l, eso.m, eso.n
    L_ = check_gain(eso, L)
    T, meth = _sampling(None, L, Ts, method)
    if T is None:
        raise OptionError("Ts must be given (or come with a discrete ESO gain): the DOBP "
                          "controller is sampled")
    N, d = predictor._samples(T)  # the "inconsistent delay" check
    if N > d:
        raise ModelError(
            f"the horizon Dt = {predictor.horizon:g} exceeds the input delay h = "
            f"{predictor.delay:g}: the prediction would need planned inputs beyond t "
            "(footnote 1 of Thm 5.2.1); use Dt <= h (Dt = h compensates the delay, 5.19)"
        )
    K_ = as_matrix("K", K, rows=m, rows_label=f"m = {m}", vector="row")
    if K_.shape[1] not in (n, l):
        raise ModelError(
            f"K must have n = {n} columns (u = K x_hat(t + Dt), 5.19) or l = {l} columns "
            f"([Kx, Kw] on [x_hat; w_hat_r](t + Dt)); got shape {K_.shape}"
        )
    lo, hi = limits(u_min, u_max, m)
    rate = check_rate_limit(rate_limit, m, T)
    op = operating_point(eso.model, None, None, x_op, u_op, y_op, None)
    disc = eso.discretize(L if isinstance(L, ObserverGain) else L_, T, method=meth)
    fns = _predictor_functions(predictor, eso, disc, K_, T, N, d, lo, hi, rate)
    for a in (K_, L_):
        a.flags.writeable = False
    ctrl = PredictorController(
        predictor=predictor, eso=eso, L=L_, K=K_, Ts=T, method=meth, u_min=lo, u_max=hi,
        delay_samples=d, horizon_samples=N, discrete=disc, **fns, rate_limit=rate,
        operating_point=op,
    )
    if certify:
        ctrl.certify()
    return ctrl


def _fmt(a: np.ndarray) -> str:
    return "[" + "; ".join(", ".join(f"{v:.6g}" for v in row) for row in np.atleast_2d(a)) + "]"
