"""High-order extended state observer (ESO) of thesis Sec. 3.4, eqs. (3.17)-(3.19).

The augmented state eta = [x; w; w'; ...; w^{(r)}] (l = n + (r+1) q) obeys (3.18)

    eta' = A_bar eta + Bu_bar u + Bw_bar w^{(r+1)},   y = C_bar eta,

with A_bar = [[A, Bw Pi], [0, Upsilon]], Pi = [I_q, 0], Upsilon the block shift, and the ESO is
(3.17a): eta_hat' = (A_bar - L C_bar) eta_hat + Bu_bar u + L y.

:meth:`ESO.place` and :meth:`ESO.bandwidth` return an :class:`ObserverGain`: the gain L with the
achieved eig(A_bar - L C_bar) of (3.19) next to the requested poles, checked against them.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal, cast

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike

from ._validation import check_instance, check_nonneg_int
from .errors import DesignError, ModelError
from .model import DisturbedModel

__all__ = ["ESO", "DiscreteObserver", "ObserverGain"]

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
        How L was designed: ``"full"``, ``"decoupled"``, ``"bandwidth"`` or ``"lmi"``.
    """

    L: np.ndarray
    eigenvalues: np.ndarray
    requested: np.ndarray | None
    method: str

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
        r_ = check_nonneg_int("r", r)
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

    def place(self, poles: ArrayLike, *, structure: Structure = "full") -> ObserverGain:
        """Observer gain L (l x p) placing eig(A_bar - L C_bar) of (3.19) at ``poles``.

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
        from ._validation import check_choice

        check_choice("structure", structure, ("full", "decoupled"))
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

    def bandwidth(self, omega_o: float) -> ObserverGain:
        """Gain L with every observer pole at ``-omega_o``: the ESO bandwidth parametrization.

        The characteristic polynomial of A_bar - L C_bar (3.19) becomes (s + omega_o)^l. The
        pole is repeated l times, which scipy's ``place_poles`` refuses beyond rank(C_bar), so
        the gain is built per output channel: the decoupled chains of :meth:`place` when the
        model has that structure, the exact single-output (Ackermann) construction when
        p = 1, and otherwise the single-output construction on the first output combination
        ``f^T y`` (a unit vector, or the sum of outputs) that keeps (A_bar, f^T C_bar)
        observable, ``L = l f^T``.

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
        from ._validation import check_positive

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
            O = _obsv(self.A, f @ self.C)
            c = np.linalg.cond(_balanced_obsv(self.A, f @ self.C))
            if np.linalg.matrix_rank(O) == self.l and (best is None or c < best[0]):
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

    def discretize(self, L: ArrayLike | ObserverGain, Ts: float, *,
                   method: str = "zoh") -> DiscreteObserver:
        """Exact sampled observer of (3.17a) by block-matrix exponentials (Van Loan): see
        :class:`DiscreteObserver` (``"zoh"`` or ``"foh"`` hold on y, ZOH on u).

        ``L`` is an (l x p) array or an :class:`ObserverGain`.
        """
        return _discretize(self, L, Ts, method)

    def rhs_function(self, L: ArrayLike | ObserverGain) -> ca.Function:
        """CasADi Function ``eso_rhs: (eta_hat, y, u) -> eta_hat_dot`` of (3.17a) for the gain
        ``L`` (an l x p array or an :class:`ObserverGain`)."""
        L_ = _check_gain(self, L)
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
        array or an :class:`ObserverGain`."""
        return self.A - _check_gain(self, L) @ self.C

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError(f"ESO is immutable; cannot set {name!r}")

    def __repr__(self) -> str:
        return f"ESO(n={self.n}, q={self.q}, r={self.r}, l={self.l}, p={self.p})"


def _check_observable(A: np.ndarray, C: np.ndarray) -> None:
    """PBH observability test on every eigenvalue; DesignError names the unobservable mode."""
    l = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(C, 2)))
    for lam in np.unique(np.round(np.linalg.eigvals(A), 12)):
        M = np.vstack([lam * np.eye(l) - A, C.astype(complex)])
        s = np.linalg.svd(M, compute_uv=False)
        if s[-1] <= 1e-9 * scale:
            kind = "disturbance" if abs(lam) < 1e-12 else "state"
            raise DesignError(
                f"(A_bar, C_bar) is not observable (Assumption 3.3): the mode at lambda = "
                f"{lam.real:.6g}{lam.imag:+.6g}j is unobservable from y = Cy x ({kind} mode; "
                "measure more outputs or lower r / q)"
            )




def _check_gain(eso: ESO, L: ArrayLike | ObserverGain) -> np.ndarray:
    """The gain L (an array or an :class:`ObserverGain`, whose ``.L`` is taken) as an
    l x p float array; ModelError naming L otherwise."""
    from ._validation import as_matrix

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
    import scipy.linalg

    from ._validation import check_choice, check_positive

    L_ = _check_gain(eso, L)
    T = check_positive("Ts", Ts)
    check_choice("method", method, ("zoh", "foh"))
    F = eso.A - L_ @ eso.C
    B = np.hstack([eso.Bu, L_])
    l, nb = F.shape[0], B.shape[1]
    # expm([[F, B, 0], [0, 0, I/T], [0, 0, 0]] T) = [[Phi, G1, G2], ...]:
    # G1 = int_0^T e^{F s} ds B, G2 = int_0^T e^{F (T - s)} (s / T) ds B.
    M = np.zeros((l + 2 * nb, l + 2 * nb))
    M[:l, :l] = F * T
    M[:l, l : l + nb] = B * T
    M[l : l + nb, l + nb :] = np.eye(nb)
    E = scipy.linalg.expm(M)
    Phi = E[:l, :l]
    G1 = E[:l, l : l + nb]
    G2 = E[:l, l + nb :]
    m = eso.m
    Gu = G1[:, :m]
    Gamma_1 = G1[:, m:]
    Gamma_2 = G2[:, m:] if method == "foh" else np.zeros_like(Gamma_1)
    for a in (L_, Phi, Gu, Gamma_1, Gamma_2):
        a.flags.writeable = False
    return DiscreteObserver(eso, L_, T, method, Phi, Gu, Gamma_1, Gamma_2)


# --- pole placement helpers -------------------------------------------------------------------

_POLE_TOL = 1e-9


def _check_poles(name: str, poles: ArrayLike, count: int) -> np.ndarray:
    """Poles as a complex vector of ``count`` entries, closed under conjugation."""
    try:
        lam = np.asarray(poles, dtype=complex).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{name} must be a vector of complex numbers ({exc})") from exc
    if np.ndim(poles) > 1 and np.asarray(poles).ndim > 1 and 1 not in np.shape(poles):
        raise ModelError(f"{name} must be a vector; got shape {np.shape(poles)}")
    if lam.size != count:
        raise ModelError(f"{name} must have {count} entries (the observer order); got "
                         f"{lam.size}")
    if not np.all(np.isfinite(lam)):
        raise ModelError(f"{name} must be finite; got {lam}")
    scale = np.maximum(1.0, np.abs(lam))
    lam = np.where(np.abs(lam.imag) <= _POLE_TOL * scale, lam.real + 0j, lam)
    upper = [k for k in range(lam.size) if lam[k].imag > 0]
    lower = [k for k in range(lam.size) if lam[k].imag < 0]
    out = [complex(z.real) for z in lam if z.imag == 0]
    for k in upper:
        if not lower:
            raise ModelError(f"{name} must be closed under complex conjugation: "
                             f"{lam[k]:.6g} has no conjugate")
        d = [abs(lam[j] - np.conj(lam[k])) for j in lower]
        j = int(np.argmin(d))
        if d[j] > 1e-8 * scale[k]:
            raise ModelError(f"{name} must be closed under complex conjugation: "
                             f"{lam[k]:.6g} has no conjugate")
        z = 0.5 * (lam[k] + np.conj(lam[lower.pop(j)]))
        out += [z, np.conj(z)]
    if lower:
        raise ModelError(f"{name} must be closed under complex conjugation: "
                         f"{lam[lower[0]]:.6g} has no conjugate")
    return np.array(out, dtype=complex)


def _is_nested(poles: ArrayLike) -> bool:
    if isinstance(poles, np.ndarray):
        return poles.ndim == 2 and poles.shape[0] > 1 and poles.shape[1] > 1
    if isinstance(poles, (list, tuple)):
        return any(isinstance(g, (list, tuple, np.ndarray)) for g in poles)
    return False


def _as_list(poles: ArrayLike, channels: int) -> list:
    groups = list(cast("Iterable[Any]", poles))  # _is_nested(poles): a list/tuple/2-D array
    if len(groups) != channels:
        raise ModelError(f"poles given per channel must have {channels} groups (one per "
                         f"state channel); got {len(groups)}")
    return groups


def _decoupled_channels(eso: ESO) -> tuple[list[int], dict[int, tuple[int, float]]]:
    """Channel sizes per state and the disturbance (index, gain) entering each state."""
    mdl = eso.model
    n, q = mdl.n, mdl.q
    why = None
    if mdl.p != n:
        why = f"it needs every state measured (p = n); here p = {mdl.p}, n = {n}"
    elif np.linalg.cond(mdl.Cy) > 1e10:
        why = "it needs an invertible Cy (every state measured)"
    chans: dict[int, tuple[int, float]] = {}
    if why is None:
        tol = 1e-12 * max(1.0, float(np.max(np.abs(mdl.Bw))))
        for j in range(q):
            rows = np.flatnonzero(np.abs(mdl.Bw[:, j]) > tol)
            if rows.size != 1:
                why = (f"it needs each disturbance to enter one state only; disturbance {j} "
                       f"enters {rows.size} states")
                break
            i = int(rows[0])
            if i in chans:
                why = f"state {i} receives two disturbances ({chans[i][0]} and {j})"
                break
            chans[i] = (j, float(mdl.Bw[i, j]))
    if why is not None:
        raise DesignError(f"structure='decoupled' does not apply to this model: {why}; use "
                          "structure='full'")
    sizes = [1 + (eso.r + 1) * (i in chans) for i in range(n)]
    return sizes, chans


def _deal(lam: np.ndarray, sizes: list[int]) -> list[np.ndarray]:
    """Deal real poles and conjugate pairs to channels of the given sizes (balanced)."""
    atoms = [[z] for z in lam if z.imag == 0] + [[z, np.conj(z)] for z in lam if z.imag > 0]
    atoms.sort(key=lambda a: (-abs(a[0]), a[0].real, a[0].imag))
    reals_left = sum(len(a) == 1 for a in atoms)
    rem = list(sizes)
    if reals_left < sum(k % 2 for k in rem):
        raise DesignError(
            f"cannot deal the poles to the decoupled channels of sizes {sizes}: each channel "
            f"of odd size needs a real pole, and only {reals_left} of the poles are real"
        )
    groups: list[list[complex]] = [[] for _ in sizes]
    sums = [0.0] * len(sizes)
    for a in atoms:
        s = len(a)
        best = None
        for i, k in enumerate(rem):
            if k < s:
                continue
            after = rem[:i] + [k - s] + rem[i + 1:]
            if reals_left - (s == 1) < sum(v % 2 for v in after):
                continue
            key = (-k / sizes[i], sums[i], i)
            if best is None or key < best[0]:
                best = (key, i)
        if best is None:  # pragma: no cover - excluded by the parity check above
            raise DesignError(f"cannot deal the poles to channels of sizes {sizes}")
        i = best[1]
        groups[i] += a
        rem[i] -= s
        sums[i] += s * abs(a[0])
        reals_left -= s == 1
    return [np.array(g, dtype=complex) for g in groups]


def _place_decoupled(eso: ESO, groups: list[np.ndarray]) -> np.ndarray:
    sizes, chans = _decoupled_channels(eso)
    n, q = eso.n, eso.q
    M = np.zeros((eso.l, n))
    for i, (g, k) in enumerate(zip(groups, sizes, strict=True)):
        if g.size != k:
            raise ModelError(f"channel {i} needs {k} poles; got {g.size}")
        c = np.real(np.poly(g))
        M[i, i] = -c[1]
        if i in chans:
            j, b = chans[i]
            for d in range(eso.r + 1):
                M[n + d * q + j, i] = -c[d + 2] / b
    # (A_bar - L C_bar)[:, :n] = M, i.e. L Cy = A_bar[:, :n] - M (Cy invertible).
    return np.linalg.solve(eso.model.Cy.T, (eso.A[:, :n] - M).T).T


def _obsv(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    C = np.atleast_2d(C)
    rows = [C]
    for _ in range(A.shape[0] - 1):
        rows.append(rows[-1] @ A)
    return np.vstack(rows)


def _balance(A: np.ndarray) -> np.ndarray:
    import scipy.linalg

    _, (s, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return s


def _balanced_obsv(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    s = _balance(A)
    return _obsv(A * s[None, :] / s[:, None], np.atleast_2d(C) * s)


def _place_siso(A: np.ndarray, C: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Ackermann's formula L = p(A) O^{-1} e_l on the balanced realisation (any multiplicity)."""
    s = _balance(A)
    Ab = A * s[None, :] / s[:, None]
    Cb = C * s
    l = A.shape[0]
    O = _obsv(Ab, Cb)
    if np.linalg.matrix_rank(O) < l:
        raise DesignError("(A_bar, C_bar) is not observable from this output")
    c = np.real(np.poly(lam))
    pA = np.zeros_like(Ab)
    for ck in c:  # Horner: p(A) = (((A + c1) A + c2) A ...)
        pA = pA @ Ab + ck * np.eye(l)
    e = np.zeros(l)
    e[-1] = 1.0
    Lb = pA @ np.linalg.solve(O, e)
    return (s * Lb).reshape(l, 1)


def _place_mimo(A: np.ndarray, C: np.ndarray, lam: np.ndarray) -> np.ndarray:
    import scipy.signal

    p = C.shape[0]
    vals, counts = np.unique(np.round(lam, 9), return_counts=True)
    if counts.max() > p:
        z = complex(vals[int(np.argmax(counts))])
        zs = f"{z.real:.6g}" if z.imag == 0 else f"{z:.6g}"
        raise DesignError(
            f"structure='full' cannot place the pole {zs} {counts.max()} times with "
            f"p = {p} outputs (multiplicity at most rank(C_bar) = {p}); use distinct poles, "
            "structure='decoupled' or bandwidth()"
        )
    try:
        with warnings.catch_warnings():
            # YT's "convergence not reached" concerns its robustness criterion only; the poles
            # are placed (checked below).
            warnings.simplefilter("ignore", UserWarning)
            res = scipy.signal.place_poles(A.T, C.T, lam, method="YT", maxiter=100)
    except ValueError as exc:
        raise DesignError(f"pole placement failed: {exc}") from exc
    return np.asarray(res.gain_matrix).T  # the poles are checked by _gain


# --- the check of every placement -------------------------------------------------------------

_PLACE_RTOL = 1e-6  # relative tolerance on a simple pole (of max(1, the largest modulus))
_CLUSTER = 1e-3  # poles within this fraction of the largest modulus count as repeated


def _gain(eso: ESO, L: np.ndarray, lam: np.ndarray, method: str, *,
          how: str | None = None) -> ObserverGain:
    """The :class:`ObserverGain` of a placement, after checking what it placed.

    L must be finite, and each requested pole must be matched (one-to-one, by a minimum-cost
    assignment) by an achieved eigenvalue of A_bar - L C_bar within ``tol = 1e-6 max(1, S)``,
    S the largest requested modulus. Requested poles closer than 1e-3 S (chained) form a
    cluster of k, a k-fold root whose achieved copies spread by nature: a polynomial correct
    to a relative 1e-6 in its coefficients has its k-fold roots within 2 (1e-6)^(1/k) S (the
    binomial coefficients of (s - z)^k sum to 2^k). Each copy may lie that far, and the
    cluster's mean, which is well-conditioned, must lie within ``tol`` of the requested mean.
    DesignError names the missed pole and where it landed.
    """
    import scipy.optimize
    import scipy.sparse.csgraph

    how = how or f"the {method!r} placement"
    L = np.array(L, dtype=float)
    if not np.all(np.isfinite(L)):
        raise DesignError(f"{how} failed: L has NaN or Inf entries (shape {L.shape})")
    got = np.linalg.eigvals(eso.A - L @ eso.C)
    if not np.all(np.isfinite(got)):  # pragma: no cover - a finite matrix has finite eigenvalues
        raise DesignError(f"{how} failed: eig(A_bar - L C_bar) is not finite")
    lam = np.asarray(lam, dtype=complex)
    S = float(np.max(np.abs(lam), initial=0.0))
    tol = _PLACE_RTOL * max(1.0, S)
    near = np.abs(lam[:, None] - lam[None, :]) <= _CLUSTER * S
    _, label = scipy.sparse.csgraph.connected_components(near, directed=False)
    mult = np.bincount(label)[label]
    tols = np.where(mult > 1, np.maximum(tol, 2.0 * _PLACE_RTOL ** (1.0 / mult) * (S or 1.0)),
                    tol)
    dist = np.abs(lam[:, None] - got[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(dist)
    matched = np.empty_like(got)
    matched[rows] = got[cols]
    err = np.abs(matched - lam)
    bad = np.flatnonzero(err > tols)
    if bad.size:
        i = int(bad[np.argmax(err[bad] / tols[bad])])
        times = f" (requested {mult[i]} times)" if mult[i] > 1 else ""
        raise DesignError(
            f"{how} missed the pole {_fmt_pole(lam[i])}{times}: it was placed at "
            f"{_fmt_pole(matched[i])} (error {err[i]:.3g} > tolerance {tols[i]:.3g}); L is "
            "too ill-conditioned for these poles to survive rounding (spread the poles less, "
            "lower r, or use another structure)"
        )
    for c in np.unique(label[mult > 1]):
        group = label == c
        mean = complex(np.mean(matched[group]))
        want = complex(np.mean(lam[group]))
        if abs(mean - want) > tol:
            z = lam[np.flatnonzero(group)[0]]
            raise DesignError(
                f"{how} missed the pole {_fmt_pole(z)} (requested {int(group.sum())} times): "
                f"its achieved copies average {_fmt_pole(mean)} (error {abs(mean - want):.3g} "
                f"> tolerance {tol:.3g})"
            )
    requested = lam.real.copy() if not np.any(lam.imag) else lam.copy()
    if not np.any(matched.imag):
        matched = matched.real.copy()
    for arr in (L, matched, requested):
        arr.flags.writeable = False
    return ObserverGain(L=L, eigenvalues=matched, requested=requested, method=method)


def _fmt_pole(z: complex) -> str:
    z = complex(z)
    return f"{z.real:.6g}" if z.imag == 0 else f"{z:.6g}"
