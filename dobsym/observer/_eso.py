"""High-order extended state observer (ESO) of thesis Sec. 3.4, eqs. (3.17)-(3.19).

The augmented state eta = [x; w; w'; ...; w^{(r)}] (l = n + (r+1) q) obeys (3.18)

    eta' = A_bar eta + Bu_bar u + Bw_bar w^{(r+1)},   y = C_bar eta,

with A_bar = [[A, Bw Pi], [0, Upsilon]], Pi = [I_q, 0], Upsilon the block shift, and the ESO is
(3.17a): eta_hat' = (A_bar - L C_bar) eta_hat + Bu_bar u + L y.

:meth:`ESO.place` and :meth:`ESO.bandwidth` return an :class:`ObserverGain`: the gain L with the
achieved eig(A_bar - L C_bar) of (3.19) next to the requested poles, checked against them.
The placement algorithms and that check live in the private ``dobsym._placement``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from .._linalg import hold_integrals
from .._validation import check_all_finite, check_instance, check_int
from ..errors import DesignError, ModelError, OptionError
from ..feedback import uncontrollable_block
from ..model import DisturbedModel
from ._placement import (
    _as_list,
    _balanced_obsv,
    _check_placement,
    _check_poles,
    _deal,
    _decoupled_channels,
    _is_nested,
    _place_decoupled,
    _place_mimo,
    _place_siso,
)

__all__ = ["ESO", "DiscreteObserver", "ObserverGain"]

_EPS = float(np.finfo(float).eps)

Structure = Literal["full", "decoupled"]


@dataclass(frozen=True, eq=False)
class ObserverGain:
    """An ESO gain L of (3.17a) with the observer eigenvalues it achieves, eig(A_bar - L C_bar)
    of the error dynamics (3.19), next to the ones requested (like scipy's ``place_poles``).

    Returned by :meth:`ESO.place` and :meth:`ESO.bandwidth`; :class:`dobsym.ObserverLMI`
    (Lemma 3.4.1) extends it. Accepted wherever a gain L is (``np.asarray(gain)`` is ``L``).

    Attributes
    ----------
    L : ndarray (l, p)
        The observer gain (read-only).
    eigenvalues : ndarray (l,)
        The achieved eig(A_bar - L C_bar) of (3.19) (read-only); when poles were requested,
        ``eigenvalues[i]`` is the achieved pole matched to ``requested[i]``.
    requested : ndarray (l,) or None
        The requested poles (read-only), or None when the design requests none (LMI).
    method : str
        How L was designed: ``"full"``, ``"decoupled"``, ``"bandwidth"``, ``"kalman"`` or
        ``"lmi"``.
    Ts : float or None
        The time domain of the gain: None for a continuous-time ESO (3.17a) (eigenvalues in
        the s-plane), the sample time for a discrete-time ESO designed on the exactly
        discretized augmented model (eigenvalues of its error matrix, z-plane).
    form : str or None
        For a discrete gain, ``"predictor"`` (L = Lp, error matrix Phi_a - Lp C) or
        ``"current"`` (the current estimator, L = Lc, error matrix (I - Lc C) Phi_a); see
        :mod:`dobsym._discrete_eso`. :func:`dobsym.controller` takes Ts and the form from it.
    """

    L: np.ndarray
    eigenvalues: np.ndarray
    requested: np.ndarray | None
    method: str
    Ts: float | None = None
    form: str | None = None

    @property
    def mismatch(self) -> float | None:
        """The largest ``|eigenvalues[i] - requested[i]|``, or None when none were requested.

        A pole requested k times (a k-fold root) is by nature ill-conditioned: its achieved
        copies spread by about the k-th root of the rounding error around it.
        """
        if self.requested is None:
            return None
        return float(np.max(np.abs(self.eigenvalues - self.requested), initial=0.0))

    def __array__(self, dtype: Any = None, copy: bool | None = None) -> np.ndarray:
        if copy:
            return np.array(self.L, dtype=dtype, copy=True)
        if copy is False and dtype is not None and np.dtype(dtype) != self.L.dtype:
            raise ModelError("ObserverGain: converting L to another dtype needs a copy")
        return np.asarray(self.L, dtype=dtype)

    def __repr__(self) -> str:
        l, p = self.L.shape
        L = (np.array2string(self.L, precision=4, separator=", ", max_line_width=10**6)
             .replace("\n", "") if self.L.size <= 12 else f"<{l} x {p} array>")
        req = "None" if self.requested is None else _fmt_poles(self.requested)
        return (f"{type(self).__name__}(method={self.method!r}, L={L},\n  requested={req},\n"
                f"  eigenvalues={_fmt_poles(self.eigenvalues)})")


def _fmt_poles(z: np.ndarray, limit: int = 8) -> str:
    """Poles as a short list: 4 significant digits, imaginary parts below 1e-6 of the
    largest modulus shown as real (the spread of repeated poles)."""
    z = np.asarray(z).reshape(-1)
    scale = float(np.max(np.abs(z), initial=0.0)) or 1.0
    out = []
    for v in z[:limit]:
        v = complex(v)
        re = 0.0 if abs(v.real) <= 1e-12 * scale else v.real
        if abs(v.imag) <= 1e-6 * scale:
            out.append(f"{re:.4g}")
        else:
            out.append(f"{re:.4g}{v.imag:+.4g}j")
    more = f", ... ({z.size} in all)" if z.size > limit else ""
    return "[" + ", ".join(out) + more + "]"


class ESO:
    """Augmented matrices of the high-order ESO (3.17)/(3.18) for a disturbed model.

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (2.8).
    r : int
        Number of disturbance derivatives estimated beyond w itself (w, ..., w^{(r)}).

    Attributes
    ----------
    A : ndarray (l, l)
        A_bar of (3.17).
    Bu : ndarray (l, m)
        Bu_bar = [Bu; 0].
    C : ndarray (p, l)
        C_bar = [Cy, 0].
    Bw : ndarray (l, q)
        Bw_bar = [0; ...; 0; I_q] of (3.18), the entry of w^{(r+1)}.
    l : int
        Augmented size n + (r+1) q.

    Raises
    ------
    DesignError
        If (A_bar, C_bar) is not observable (Assumption 3.3), naming the unobservable mode.
    """

    __slots__ = ("model", "r", "A", "Bu", "C", "Bw", "l", "n", "q", "m", "p")

    model: DisturbedModel
    r: int
    A: np.ndarray
    Bu: np.ndarray
    C: np.ndarray
    Bw: np.ndarray
    l: int
    n: int
    q: int
    m: int
    p: int

    def __init__(self, model: DisturbedModel, r: int) -> None:
        check_instance("model", model, DisturbedModel)
        r_ = check_int("r", r)
        n, m, q, p = model.n, model.m, model.q, model.p
        nd = (r_ + 1) * q
        l = n + nd
        Abar = np.zeros((l, l))
        Abar[:n, :n] = model.A
        Abar[:n, n : n + q] = model.Bw  # Bw Pi
        Abar[n : n + r_ * q, n + q :] = np.eye(r_ * q)  # Upsilon: block shift
        Bu = np.vstack([model.Bu, np.zeros((nd, m))])
        C = np.hstack([model.Cy, np.zeros((p, nd))])
        Bw = np.zeros((l, q))
        Bw[l - q :, :] = np.eye(q)
        # Observability of (A_bar, C_bar), Assumption 3.3 (PBH on every mode: all of A_bar's
        # disturbance modes sit at 0, so detectability and observability coincide there).
        _check_observable(Abar, C)
        for name, val in (("A", Abar), ("Bu", Bu), ("C", C), ("Bw", Bw)):
            val.flags.writeable = False
            object.__setattr__(self, name, val)
        for name, attr in (("model", model), ("r", r_), ("l", l), ("n", n), ("q", q), ("m", m),
                           ("p", p)):
            object.__setattr__(self, name, attr)

    # --- gains ------------------------------------------------------------------------------

    def place(self, poles: ArrayLike, *, structure: Structure = "full",
              Ts: float | None = None, domain: Literal["s", "z"] = "s",
              form: Literal["predictor", "current"] = "current") -> ObserverGain:
        """Observer gain L (l x p) placing eig(A_bar - L C_bar) of (3.19) at ``poles``.

        With ``Ts`` the gain is that of the *discrete-time* ESO designed on the exactly
        discretized augmented model (:mod:`dobsym._discrete_eso`): ``domain="s"`` maps the
        s-plane ``poles`` by z = exp(lambda Ts), ``domain="z"`` takes z-plane poles; the
        eigenvalues of the error matrix of ``form`` (``"current"``: the current estimator,
        whose estimate for u_k already includes y_k; ``"predictor"``) are placed there, MIMO
        (``structure="full"``). The result carries ``Ts`` and ``form``, and
        :func:`dobsym.controller` uses them.

        Parameters
        ----------
        poles : array_like
            ``l`` poles, closed under complex conjugation, in the open left half-plane for a
            convergent observer (not enforced: any location is placed). With
            ``structure="decoupled"`` a sequence of per-channel sequences is also accepted,
            one per state, each as long as that channel (see below).
        structure : {"full", "decoupled"}
            ``"full"`` (default): generic MIMO placement, scipy's Yang-Tits ``place_poles`` for
            p > 1 (a pole may then be repeated at most rank(C_bar) = p times) and an exact
            observer-canonical (Ackermann) construction on a balanced realisation for p = 1
            (any multiplicity).
            ``"decoupled"``: for models where each measured output observes its own state and
            disturbance chain (Cy invertible, each disturbance entering one state only, as in
            MAGLEV with Cy = Bw = I3). L cancels the state coupling of A_bar so that the error
            dynamics (3.19) split into one chain per state,
            ``e_xi' = -c_1 e_xi + b e_w, e_w^{(k)}' = -l_{k+1} e_xi + e_w^{(k+1)}``,
            each with the characteristic polynomial of the poles dealt to it; this is the
            structure of the L printed in Sec. 3.5.3. A flat list of poles is dealt to the
            channels in order of decreasing modulus, each real pole or conjugate pair to the
            channel with the most room left (ties: the smallest sum of moduli so far), so the
            channels get similar pole sets.
        Ts : float, optional
            Sample time of the discrete-time ESO described above (``structure="full"`` only);
            None (default): the continuous-time gain.
        domain : {"s", "z"}
            With ``Ts``: s-plane poles mapped by exp(lambda Ts) (default) or z-plane poles.
        form : {"current", "predictor"}
            With ``Ts``: the discrete ESO's form (default ``"current"``).

        The structure matters: with the same 12 poles near -20, the generic MIMO placement on
        MAGLEV gives a strongly cross-coupled L under which the nonlinear MAGLEV of Sec. 3.5
        loses levitation, while the decoupled L reproduces the thesis' behaviour.

        Every placement is checked: each requested pole must be matched by a distinct achieved
        eigenvalue of A_bar - L C_bar within a relative tolerance of 1e-6 (of the largest
        modulus, at least 1), loosened to (1e-6)^(1/k) for a pole requested k times (within
        0.1 % of each other), whose achieved copies spread by nature about the k-th root of
        the rounding error; a cluster of such copies must still average to the requested
        value within 1e-6.

        Returns
        -------
        ObserverGain
            ``L`` (l x p), the achieved ``eigenvalues`` (matched to ``requested``, the poles
            as dealt to the channels for ``"decoupled"``) and ``method`` (the structure).
            ``np.asarray(gain)`` is ``L``; any function taking an L takes the result.

        Raises
        ------
        ModelError
            Wrong number of poles, poles not finite or not closed under conjugation.
        OptionError
            Unknown structure.
        DesignError
            ``"decoupled"`` on a model without that structure, a multiplicity that the
            generic placement cannot achieve with p outputs, or a placement that missed a
            pole (e.g. the single-output construction at a high order, whose gain is too
            ill-conditioned for the poles to survive rounding), naming the pole and where it
            landed.
        """
        from .._validation import check_choice

        check_choice("structure", structure, ("full", "decoupled"))
        check_choice("domain", domain, ("s", "z"))
        if Ts is not None:
            return self._place_sampled(poles, structure, Ts, domain, form)
        if domain != "s":
            raise OptionError("domain='z' places z-plane poles of a discrete ESO: give Ts")
        if structure == "decoupled":
            sizes, _ = _decoupled_channels(self)
            if _is_nested(poles):
                groups = [_check_poles(f"poles[{i}]", g, k) for i, (g, k) in
                          enumerate(zip(_as_list(poles, len(sizes)), sizes, strict=True))]
            else:
                groups = _deal(_check_poles("poles", poles, self.l), sizes)
            L = _place_decoupled(self, groups)
            return _gain(self, L, np.concatenate(groups), "decoupled")
        lam = _check_poles("poles", poles, self.l)
        if self.p == 1:
            return _gain(self, _place_siso(self.A, self.C, lam), lam, "full",
                         how="the single-output (Ackermann) placement")
        return _gain(self, _place_mimo(self.A, self.C, lam), lam, "full",
                     how="the Yang-Tits placement")

    def _place_sampled(self, poles: ArrayLike, structure: str, Ts: float, domain: str,
                       form: str) -> ObserverGain:
        from ._discrete import place_sampled

        if structure != "full":
            raise DesignError(
                "structure='decoupled' is a continuous-time construction (it shapes A_bar - "
                "L C_bar chain by chain); e^{A_bar Ts} couples the chains, so a discrete ESO is "
                "placed with structure='full' (or design the decoupled gain in continuous "
                "time and let controller(..., Ts=) discretize it)")
        L, matched, requested = place_sampled(self, poles, Ts, domain=domain, form=form)
        return ObserverGain(L=L, eigenvalues=matched, requested=requested, method="full",
                            Ts=float(Ts), form=form)

    def kalman(self, Q_w: ArrayLike, R_v: ArrayLike, *, Ts: float | None = None,
               Q_x: ArrayLike | None = None,
               form: Literal["predictor", "current"] = "current") -> ObserverGain:
        """The steady-state Kalman ESO: the gain that trades estimation speed against noise.

        The augmented model (3.18) driven by white noise w^{(r+1)} of intensity ``Q_w`` at the
        end of the disturbance chain (and ``Q_x`` on the states), measured with noise ``R_v``.
        Continuous (``Ts=None``): the filter ARE
        ``A P + P A' - P C' R_v^{-1} C P + G Q G' = 0``, ``L = P C' R_v^{-1}``. Sampled: the
        noise intensity discretized exactly (Van Loan) and the DARE on the exactly discretized
        model, ``Lc = P C' (C P C' + R_v)^{-1}`` (``form="current"``) or ``Lp = Phi_a Lc``
        (``"predictor"``). A larger Q_w / R_v gives a faster, noisier observer.

        Parameters
        ----------
        Q_w : array_like (q, q)
            Intensity of the white noise w^{(r+1)} that drives the end of each disturbance
            chain (symmetric positive semidefinite).
        R_v : array_like (p, p)
            Measurement noise: its intensity in continuous time, the covariance of the samples
            with ``Ts`` (symmetric positive definite).
        Ts : float, optional
            Sample time of a discrete-time Kalman ESO; None (default): continuous time.
        Q_x : array_like (n, n), optional
            Intensity of process noise on the states x (default none).
        form : {"current", "predictor"}
            With ``Ts``: the current-estimator gain Lc (default) or the predictor gain Lp.

        Returns
        -------
        ObserverGain
            ``method="kalman"``; with ``Ts``, it carries ``Ts`` and ``form``.

        Raises
        ------
        ModelError
            Q_w, R_v or Q_x of the wrong shape or not finite.
        DesignError
            R_v not positive definite, Q not positive semidefinite, or no stabilizing
            solution (the noise does not reach an unstable or marginal mode: add Q_x).
        """
        from ._discrete import kalman_gain

        L, eig = kalman_gain(self, Q_w, R_v, Ts=Ts, Q_x=Q_x, form=form)
        for a in (L, eig):
            a.flags.writeable = False
        return ObserverGain(L=L, eigenvalues=eig, requested=None, method="kalman",
                            Ts=None if Ts is None else float(Ts),
                            form=None if Ts is None else form)

    def bandwidth(self, omega_o: float) -> ObserverGain:
        """Gain L with every observer pole at ``-omega_o``: the ESO bandwidth parametrization.

        The characteristic polynomial of A_bar - L C_bar (3.19) becomes (s + omega_o)^l. The
        pole is repeated l times, which scipy's ``place_poles`` refuses beyond rank(C_bar), so
        the gain is built per output channel: the decoupled chains of :meth:`place` when the
        model has that structure, the exact single-output (Ackermann) construction when
        p = 1, and otherwise the single-output construction on the first output combination
        ``f^T y`` (a unit vector, or the sum of outputs) that keeps (A_bar, f^T C_bar)
        observable, ``L = l f^T``.

        Parameters
        ----------
        omega_o : float
            The observer bandwidth (rad per time unit, > 0): every pole at ``-omega_o``.

        Returns
        -------
        ObserverGain
            ``L`` (l x p) with ``method="bandwidth"``, ``requested`` = l copies of
            ``-omega_o`` and the achieved ``eigenvalues``, checked as in :meth:`place`.

        Raises
        ------
        ModelError
            ``omega_o`` not finite and > 0.
        DesignError
            No single output combination observes (A_bar, C_bar), or the construction
            missed the pole (naming where it landed).

        Examples
        --------
        The ESO of Sec. 4.4 (x' = x + u + w, r = 0) with L = [41, 400]^T has both poles at -20:

        >>> import dobsym
        >>> eso = dobsym.ESO(dobsym.examples.coupled_scalar().model, 0)
        >>> gain = eso.bandwidth(20.0)
        >>> gain
        ObserverGain(method='bandwidth', L=[[ 41.], [400.]],
          requested=[-20, -20],
          eigenvalues=[-20, -20])
        >>> gain.L.ravel().round(6).tolist()
        [41.0, 400.0]
        """
        from .._validation import check_positive

        w0 = check_positive("omega_o", omega_o)
        L, how = self._bandwidth_gain(w0)
        return _gain(self, L, np.full(self.l, -w0, dtype=complex), "bandwidth", how=how)

    def _bandwidth_gain(self, w0: float) -> tuple[np.ndarray, str]:
        """The unchecked L of :meth:`bandwidth` and the construction used (for the message).

        Also the reference observer of the LMI scaling (dobsym.lmi), where an inaccurate
        placement is harmless."""
        lam = np.full(self.l, -w0, dtype=complex)
        try:
            sizes, _ = _decoupled_channels(self)
        except DesignError:
            sizes = None
        if sizes is not None:
            L = _place_decoupled(self, [np.full(k, -w0, dtype=complex) for k in sizes])
            return L, "the decoupled construction"
        if self.p == 1:
            return (_place_siso(self.A, self.C, lam),
                    "the single-output (Ackermann) construction")
        candidates = [np.eye(self.p)[i] for i in range(self.p)] + [np.ones(self.p)]
        best = None
        for f in candidates:
            fC = (f @ self.C).reshape(1, -1)
            if uncontrollable_block(self.A.T, fC.T).size:  # not observable from f^T y
                continue
            c = np.linalg.cond(_balanced_obsv(self.A, fC))
            if best is None or c < best[0]:
                best = (c, f)
        if best is None:
            raise DesignError(
                "bandwidth: no single output combination (unit vectors, sum of outputs) "
                "observes (A_bar, C_bar); use place(..., structure='full') with distinct poles"
            )
        f = best[1]
        l1 = _place_siso(self.A, f.reshape(1, -1) @ self.C, lam)
        return (l1 @ f.reshape(1, -1),
                f"the single-output construction on f^T y (f = {f.tolist()})")

    # --- discretization and CasADi ----------------------------------------------------------

    def discretize(self, L: ArrayLike | ObserverGain, Ts: float | None = None, *,
                   method: str | None = None) -> DiscreteObserver:
        """The sampled observer of gain ``L``: see :class:`DiscreteObserver`.

        A continuous gain (an array, or an :class:`ObserverGain` with ``Ts=None``) is
        discretized exactly by block-matrix exponentials (Van Loan), with ``method`` the hold
        on y, ``"zoh"`` (default) or ``"foh"`` (u is held). A discrete gain (``L.Ts`` set,
        from ``place(..., Ts=)``, ``kalman(..., Ts=)`` or the sampled LMI) is realised as it
        was designed: ``Ts`` and ``method`` may be omitted, or must equal ``L.Ts`` and
        ``L.form``.

        Parameters
        ----------
        L : array_like (l, p) or ObserverGain
            The observer gain, continuous or discrete.
        Ts : float, optional
            The sample time (required for a continuous gain).
        method : {"zoh", "foh"} or {"current", "predictor"}, optional
            The hold on y of a continuous gain (default ``"zoh"``), or the form of a
            discrete gain (default its own).

        Returns
        -------
        DiscreteObserver
        """
        if isinstance(L, ObserverGain) and L.Ts is not None:
            return _sampled_realisation(self, L, Ts, method)
        if Ts is None:
            raise OptionError("Ts must be given to discretize a continuous-time ESO gain")
        return _discretize(self, L, Ts, "zoh" if method is None else method)

    def rhs_function(self, L: ArrayLike | ObserverGain) -> ca.Function:
        """CasADi Function ``eso_rhs: (eta_hat, y, u) -> eta_hat_dot`` of (3.17a) for the gain
        ``L`` (an l x p array or an :class:`ObserverGain`).

        Parameters
        ----------
        L : array_like (l, p) or ObserverGain
            The (continuous-time) observer gain.
        """
        L_ = check_gain(self, L)
        eta = ca.SX.sym("eta_hat", self.l)
        y = ca.SX.sym("y", self.p)
        u = ca.SX.sym("u", self.m)
        F = self.A - L_ @ self.C
        rhs = (ca.mtimes(ca.DM(F), eta) + ca.mtimes(ca.DM(self.Bu), u)
               + ca.mtimes(ca.DM(L_), y))
        return ca.Function("eso_rhs", [eta, y, u], [rhs], ["eta_hat", "y", "u"],
                           ["eta_hat_dot"])

    def error_matrix(self, L: ArrayLike | ObserverGain) -> np.ndarray:
        """A_bar - L C_bar, the matrix of the estimation error dynamics (3.19), for an (l x p)
        array or an :class:`ObserverGain`.

        Parameters
        ----------
        L : array_like (l, p) or ObserverGain
            The observer gain.

        Returns
        -------
        ndarray (l, l)
        """
        return self.A - check_gain(self, L) @ self.C

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"ESO is immutable; cannot set {name!r}")

    def __repr__(self) -> str:
        return f"ESO(n={self.n}, q={self.q}, r={self.r}, l={self.l}, p={self.p})"


def _check_observable(A: np.ndarray, C: np.ndarray) -> None:
    """Observability of (A_bar, C_bar) (Assumption 3.3); DesignError names an unobservable mode.

    The unobservable modes are the eigenvalues of the block of the observability staircase
    (the controllability staircase of (A^T, C^T), :func:`dobsym._dobc.uncontrollable_block`:
    balanced, rank decisions at the rounding level): one O(l^3) decomposition instead of a
    PBH SVD per eigenvalue, and no false diagnosis for widely spread modes. The mode named is
    the first in the order (Re, Im).
    """
    Auo = uncontrollable_block(A.T, C.T)
    if not Auo.size:
        return
    k = Auo.shape[0]
    scale = max(float(np.linalg.norm(A, 2)), float(np.finfo(float).tiny))
    lam_all = np.linalg.eigvals(Auo)
    # 0 is an unobservable mode when Auo is singular (singular values are well conditioned;
    # the eigenvalues of a nilpotent cluster spread by about the k-th root of the rounding)
    zero = float(np.linalg.svd(Auo, compute_uv=False)[-1]) <= 100 * k * _EPS * scale
    radius = scale * (100 * _EPS) ** (1.0 / k)
    if zero:
        lam_all = np.where(np.abs(lam_all) <= radius, 0j, lam_all)
    lam = complex(sorted(lam_all, key=lambda z: (round(z.real, 9), z.imag))[0])
    kind = "disturbance" if zero and lam == 0 else "state"
    raise DesignError(
        f"(A_bar, C_bar) is not observable (Assumption 3.3): the mode at lambda = "
        f"{lam.real:.6g}{lam.imag:+.6g}j is unobservable from y = Cy x ({kind} mode; "
        "measure more outputs or lower r / q)"
    )


def check_gain(eso: ESO, L: ArrayLike | ObserverGain) -> np.ndarray:
    """The gain L (an array or an :class:`ObserverGain`, whose ``.L`` is taken) as an
    l x p float array; ModelError naming L otherwise."""
    from .._validation import as_matrix

    if isinstance(L, ObserverGain):
        L = L.L
    return as_matrix("L", L, rows=eso.l, cols=eso.p, rows_label=f"l = {eso.l}",
                     cols_label=f"p = {eso.p}")


@dataclass(frozen=True, eq=False)
class DiscreteObserver:
    """Sampled ESO (3.17a) with u through a ZOH and y through a ZOH or a FOH.

    The exact discretization over one period Ts of eta' = F eta + Bu u + L y (F = A_bar - L C_bar)
    gives, with u held and y held (``"zoh"``) or linearly interpolated (``"foh"``),

        eta_{k+1} = Phi eta_k + Gamma_u u_k + Gamma_1 y_k + Gamma_2 (y_{k+1} - y_k),

    with Gamma_2 = 0 for ``"zoh"``. It is realised causally with the carried state
    ``zeta_k = eta_k - Gamma_u u_{k-1} - Gamma_2 y_k``:

        eta_hat_k = zeta_k + Gamma_u u_{k-1} + Gamma_2 y_k,
        zeta_{k+1} = Phi eta_hat_k + (Gamma_1 - Gamma_2) y_k,

    so that the observer is always fed the input actually applied over the last period.
    """

    eso: ESO
    L: np.ndarray
    Ts: float
    method: str
    Phi: np.ndarray
    Gamma_u: np.ndarray
    Gamma_1: np.ndarray
    Gamma_2: np.ndarray

    def step_function(self) -> ca.Function:
        """CasADi Function ``eso_step: (eta, y, u_prev) -> (eta_next, eta_hat)``.

        ``eta`` is the carried state zeta_k of the causal realisation above, ``y`` the sample
        y_k, ``u_prev`` the input applied over [t_{k-1}, t_k); ``eta_hat`` is the estimate
        eta_hat_k of (3.17a) at t_k.
        """
        l, p, m = self.Phi.shape[0], self.Gamma_1.shape[1], self.Gamma_u.shape[1]
        zeta = ca.SX.sym("eta", l)
        y = ca.SX.sym("y", p)
        u = ca.SX.sym("u_prev", m)
        eta_hat = zeta + ca.mtimes(ca.DM(self.Gamma_u), u) + ca.mtimes(ca.DM(self.Gamma_2), y)
        nxt = ca.mtimes(ca.DM(self.Phi), eta_hat) + ca.mtimes(
            ca.DM(self.Gamma_1 - self.Gamma_2), y)
        return ca.Function("eso_step", [zeta, y, u], [nxt, eta_hat], ["eta", "y", "u_prev"],
                           ["eta_next", "eta_hat"])


def _discretize(eso: ESO, L: ArrayLike | ObserverGain, Ts: float,
                method: str = "zoh") -> DiscreteObserver:
    """Exact discretization of the ESO (3.17a) by block-matrix exponentials (Van Loan); public
    as :meth:`ESO.discretize`."""
    from .._validation import check_choice, check_positive

    L_ = check_gain(eso, L)
    T = check_positive("Ts", Ts)
    check_choice("method", method, ("zoh", "foh"))
    F = eso.A - L_ @ eso.C
    B = np.hstack([eso.Bu, L_])
    # G1 = int_0^T e^{F s} ds B, G2 = int_0^T e^{F (T - s)} (s / T) ds B (_linalg, Van Loan)
    Phi, G1, G2 = hold_integrals(F, B, T, what="the sampled ESO (3.17a)")
    m = eso.m
    Gu = G1[:, :m]
    Gamma_1 = G1[:, m:]
    Gamma_2 = G2[:, m:] if method == "foh" else np.zeros_like(Gamma_1)
    check_all_finite("the sampled ESO (3.17a)", Phi=Phi, Gamma_u=Gu, Gamma_1=Gamma_1,
                     Gamma_2=Gamma_2)
    for a in (L_, Phi, Gu, Gamma_1, Gamma_2):
        a.flags.writeable = False
    return DiscreteObserver(eso, L_, T, method, Phi, Gu, Gamma_1, Gamma_2)


def _sampled_realisation(eso: ESO, L: ObserverGain, Ts: float | None,
                         method: str | None) -> DiscreteObserver:
    """The :class:`DiscreteObserver` of a discrete ESO gain (``L.Ts`` set)."""
    from ._discrete import discrete_realisation

    T, form = float(L.Ts), str(L.form)  # type: ignore[arg-type]  # set for a sampled gain
    if Ts is not None and abs(float(Ts) - T) > 1e-12 * T:
        raise OptionError(f"Ts = {Ts!r} differs from the sample time {T:g} the discrete ESO "
                          "gain was designed for")
    if method is not None and method != form:
        raise OptionError(f"method = {method!r} differs from the form {form!r} of the discrete "
                          "ESO gain (it was designed for that form)")
    L_ = check_gain(eso, L)
    real = discrete_realisation(eso, L_, T, form)
    check_all_finite("the discrete ESO", Phi=real.Phi, Gamma_u=real.Gamma_u)
    for a in (L_, real.Phi, real.Gamma_u, real.Gamma_1, real.Gamma_2):
        a.flags.writeable = False
    return DiscreteObserver(eso, L_, T, form, real.Phi, real.Gamma_u, real.Gamma_1,
                            real.Gamma_2)


def _gain(eso: ESO, L: np.ndarray, lam: np.ndarray, method: str, *,
          how: str | None = None) -> ObserverGain:
    """The :class:`ObserverGain` of a placement, after checking what it placed
    (:func:`dobsym._placement._check_placement`: each requested pole matched by an achieved
    eigenvalue of A_bar - L C_bar; DesignError names the missed pole and where it landed)."""
    how = how or f"the {method!r} placement"
    L_, matched, requested = _check_placement(eso.A, eso.C, L, lam, how)
    return ObserverGain(L=L_, eigenvalues=matched, requested=requested, method=method)
