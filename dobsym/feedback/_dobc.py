"""Optimal DOBC synthesis of Thm 3.3.1 and the classical rejection baseline (3.24)/(3.29).

The preview-optimal control (3.9) of the disturbed model (2.8) for the cost (2.9) is

    u_gamma(t) = Kx x(t) + Kv int_t^inf e^{Acl^T (s - t)} S Bw w(s) ds,

and Thm 3.3.1 truncates the integral by recursive integration by parts into

    u(t) = Kx x_hat(t) + Kv Phi w_hat_r(t) = Kx x_hat + sum_i Kw[i] w_hat^{(i)}(t)    (3.10)

with Phi = [(-Acl^T)^{-1} S Bw, ..., (-Acl^T)^{-(r+1)} S Bw]  (3.12).
"""

from __future__ import annotations

import functools
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._validation import (
    as_array,
    as_estimates,
    as_matrix,
    as_vector,
    check_all_finite,
    check_instance,
    check_int,
    check_positive,
)
from ..errors import DesignError, ModelError
from ..model import DisturbedModel

__all__ = ["DOBC", "dobc", "rejection_gain", "check_stabilizable", "check_detectable"]

_EPS = float(np.finfo(float).eps)


def _fmt_mode(lam: complex) -> str:
    if abs(lam.imag) < 1e-12:
        return f"{lam.real:.6g}"
    return f"{lam.real:.6g}{lam.imag:+.6g}j"


def _balance_pair(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(D^-1 A D, D^-1 B E): A balanced by a diagonal similarity (LAPACK gebal, no
    permutation) and the columns of B scaled to unit norm. Neither changes which modes are
    controllable; both make the rank decisions below independent of the units of the states
    and inputs."""
    if A.shape[0] > 1:
        Ab, (s, _) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    else:
        Ab, s = A.copy(), np.ones(1)
    Bb = B / s[:, None]
    norms = np.linalg.norm(Bb, axis=0)
    Bb = Bb / np.where(norms > 0, norms, 1.0)
    return np.asarray(Ab, dtype=float), Bb


def uncontrollable_block(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """The block A_uc of the controllability staircase (Kalman decomposition) of (A, B):
    its eigenvalues are the uncontrollable modes (an empty 0 x 0 array when (A, B) is
    controllable).

    Orthogonal staircase (Van Dooren 1981, Varga) on the balanced pair (:func:`_balance_pair`):
    at each step an SVD of the current input block decides its rank and Householder reflectors
    (applied to the remaining block only) split off the reached states; the next input block
    is the coupling of the reached states into the rest. A singular value counts as zero below
    the rounding level of the step, ``10 n eps`` times the norm of the block it came from (B
    for the first step, A after): a rank is lost only where the pair is within rounding of an
    uncontrollable one, whatever the spread of the modes. O(n^3) in all (each reflector is
    O(n^2), and at most n + m of them are applied).
    """
    n = A.shape[0]
    M, N = _balance_pair(A, B)
    tol_a = 10 * n * _EPS * float(np.linalg.norm(M, "fro"))
    tol = 10 * n * _EPS * float(np.linalg.norm(N, 2)) if N.size else 0.0
    while M.shape[0] and N.size:
        U, sv, _ = np.linalg.svd(N, full_matrices=False)
        rho = int(np.sum(sv > tol))
        if rho == 0:
            break
        (h, tau), _ = scipy.linalg.qr(U[:, :rho], mode="raw")
        for j in range(rho):  # M <- H_j M H_j, H_j = I - tau_j v_j v_j^T
            v = np.concatenate([[1.0], h[j + 1 :, j]])
            t = float(tau[j])
            M[j:, :] -= t * np.outer(v, v @ M[j:, :])
            M[:, j:] -= t * np.outer(M[:, j:] @ v, v)
        N, M, tol = M[rho:, :rho].copy(), M[rho:, rho:].copy(), tol_a
    return M


def check_stabilizable(A: np.ndarray, B: np.ndarray, *, what: str = "(A, Bu)") -> None:
    """Raise :class:`DesignError` naming the most unstable uncontrollable mode with Re >= 0.

    The uncontrollable modes are the eigenvalues of the staircase block
    :func:`uncontrollable_block` (scale-aware: balanced pair, rounding-level rank decisions);
    a mode counts as stable when Re < -1e-9 |lambda| (beyond rounding of the balanced A).
    """
    Auc = uncontrollable_block(A, B)
    if not Auc.size:
        return
    floor = 10 * A.shape[0] * _EPS * float(np.linalg.norm(_balance_pair(A, B)[0], "fro"))
    lam = np.linalg.eigvals(Auc)
    bad = [z for z in lam if z.real >= -(1e-9 * abs(z) + floor)]
    if bad:
        z = max(bad, key=lambda v: (v.real, abs(v.imag)))
        raise DesignError(
            f"{what} is not stabilizable (Assumption 3.1): the mode at "
            f"lambda = {_fmt_mode(complex(z))} is uncontrollable and not stable"
        )


def check_detectable(A: np.ndarray, C: np.ndarray, *, what: str = "(A, Cz)") -> None:
    """Raise :class:`DesignError` naming the most unstable unobservable mode with Re >= 0
    (the dual of :func:`check_stabilizable`)."""
    try:
        check_stabilizable(A.T, C.T, what=what)
    except DesignError as exc:
        msg = str(exc).replace("not stabilizable", "not detectable").replace(
            "uncontrollable", "unobservable"
        )
        raise DesignError(msg) from None


@dataclass(frozen=True, eq=False)
class DOBC:
    """Optimal-approximating DOBC of Thm 3.3.1 (eqs. 3.2, 3.10, 3.12).

    Attributes
    ----------
    model : DisturbedModel
        The design model.
    gamma : float
        Control weight in (2.9).
    R : ndarray (m, m)
        Control weighting matrix in (2.9).
    r : int
        Truncation order: estimates of w, w', ..., w^{(r)} are fed forward.
    S : ndarray (n, n)
        Stabilizing solution S_T of the ARE (3.2).
    Kx : ndarray (m, n)
        State-feedback (LQR) gain -(gamma R)^{-1} Bu^T S.
    Kv : ndarray (m, n)
        -(gamma R)^{-1} Bu^T.
    Acl : ndarray (n, n)
        Closed-loop matrix A + Bu Kx (Hurwitz).
    Phi : ndarray (n, (r+1) q)
        [(-Acl^T)^{-1} S Bw, ..., (-Acl^T)^{-(r+1)} S Bw], eq. (3.12).
    Kw : tuple of ndarray (m, q)
        K_{w,i} = Kv Phi_i, i = 0..r: the gain on the i-th disturbance derivative.
    K : ndarray (m, n + (r+1) q)
        [Kx, Kv Phi], the gain on the ESO state in (3.17b).
    are_residual : float
        Relative Frobenius residual of (3.2) at S.
    convergence_bandwidth : float
        min |eig(Acl)|: the series behind Thm 3.3.1 converges for sinusoidal disturbances
        slower than this (rad per time unit) and diverges above it. Sampled design:
        min |log(eig(Acl))| / Ts, the same rate for the equivalent continuous-time modes.
    Ts : float or None
        None: the continuous-time design of Thm 3.3.1. A sample time: the sampled-data design
        (:mod:`dobsym._dobc_sampled`) that minimizes the continuous cost (2.9) over inputs held
        by a ZOH of period Ts — exactly optimal for w a polynomial of degree <= r. Then ``S``
        solves the DARE of the discretized problem, ``Acl`` = Ad + Bd Kx is the discrete closed
        loop, ``Kv`` = -(R_d + Bd' S Bd)^{-1} (m x m) and ``Phi`` the m x (r+1) q matrix with
        ``Kv Phi`` = [K_w,0, ..., K_w,r] (no (3.12) form), and ``are_residual`` is the DARE's.
    Sr : ndarray (n_z, n_rho) or None
        Reference tracking (``dobc(..., reference=)``): the selection matrix of the tracked
        output ``z = Cz x - Sr rho`` in (2.9); None without tracking.
    Kr : tuple of ndarray (m, n_rho)
        K_r,i, i = 0..r: the gain on the i-th derivative of the reference rho (continuous:
        ``Kv (-Acl^T)^{-(i+1)} (-Cz^T Sr)``; sampled: on rho^(i)(t_k)); empty without tracking
        (:mod:`dobsym._dobc_reference`). The law is ``u = Kx x + sum Kw[i] w^(i) +
        sum Kr[i] rho^(i)``.

    Notes
    -----
    The assumption behind r: the law (3.10) feeds forward the ESO's estimates of w, ..., w^(r);
    it is the optimal approximation when w is smooth with a bounded (r+1)-th derivative
    (bound (3.16)). A step disturbance has impulses as derivatives, so with r >= 1 the
    estimated impulse is fed forward (a transient r = 0 does not have); a ramp, or any
    polynomial of degree <= r, is rejected without a steady error only with r >= its degree.
    ``dobsym design`` shows the step and ramp responses for r' = 0..r side by side.
    """

    model: DisturbedModel
    gamma: float
    R: np.ndarray
    r: int
    S: np.ndarray
    Kx: np.ndarray
    Kv: np.ndarray
    Acl: np.ndarray
    Phi: np.ndarray
    Kw: tuple[np.ndarray, ...]
    K: np.ndarray
    are_residual: float
    convergence_bandwidth: float
    Ts: float | None = None
    Sr: np.ndarray | None = None
    Kr: tuple[np.ndarray, ...] = ()
    _lu: tuple = field(repr=False, compare=False, default=())

    def __repr__(self) -> str:
        def row(a: np.ndarray) -> str:
            return np.array2string(a, precision=5, separator=", ", max_line_width=10**6)

        G = self.model
        ts = "" if self.Ts is None else f"Ts={self.Ts:g}, "
        lines = [
            f"DOBC(r={self.r}, {ts}gamma={self.gamma:g}, n={G.n}, m={G.m}, q={G.q}, "
            f"are_residual={self.are_residual:.2e}, "
            f"convergence_bandwidth={self.convergence_bandwidth:.4g},",
            f"  Kx={row(self.Kx)},",
        ]
        lines += [f"  Kw[{i}]={row(k)}," for i, k in enumerate(self.Kw)]
        lines += [f"  Kr[{i}]={row(k)}," for i, k in enumerate(self.Kr)]
        return "\n".join(lines)[:-1] + ")"

    @property
    def Kw_stacked(self) -> np.ndarray:
        """Kv Phi, the (m, (r+1) q) gain on the stacked disturbance state w_r."""
        return self.K[:, self.model.n :]

    @property
    def Kr_stacked(self) -> np.ndarray:
        """[Kr[0], ..., Kr[r]], the (m, (r+1) n_rho) gain on the stacked reference rho_r
        (m x 0 without tracking)."""
        if not self.Kr:
            return np.zeros((self.model.m, 0))
        return np.hstack(self.Kr)

    def u(self, x_hat: ArrayLike, w_hat_r: ArrayLike,
          rho_r: ArrayLike | None = None) -> np.ndarray:
        """Evaluate the DOBC law (3.10), u = Kx x_hat + Kv Phi w_hat_r (+ Kr rho_r).

        ``w_hat_r`` stacks [w, w', ..., w^{(r)}] ((r+1) q entries), or is a (r+1, q) array
        whose row i is the i-th derivative; ``rho_r`` likewise the reference and its
        derivatives (designs with ``reference=`` only; zero when omitted). Returns an (m,)
        array.

        Parameters
        ----------
        x_hat : array_like (n,)
            The state estimate.
        w_hat_r : array_like ((r+1) q,) or (r+1, q)
            The estimates of the disturbance and its first r derivatives.
        rho_r : array_like ((r+1) n_rho,) or (r+1, n_rho), optional
            The reference and its first r derivatives (tracking designs only).

        Returns
        -------
        ndarray (m,)
        """
        x, w = as_estimates(x_hat, w_hat_r, n=self.model.n, q=self.model.q, r=self.r,
                            error=ModelError)
        u = self.Kx @ x + self.Kw_stacked @ w
        if rho_r is not None:
            if self.Sr is None:
                raise ModelError("rho_r needs a design with reference tracking "
                                 "(dobc(..., reference=True | Sr))")
            nr = self.Sr.shape[1]
            rho = as_array("rho_r", rho_r, what="vector")
            if rho.ndim == 2 and rho.shape == (self.r + 1, nr):
                rho = rho.reshape(-1)
            rho = as_vector("rho_r", rho, size=(self.r + 1) * nr)
            u = u + self.Kr_stacked @ rho
        return u

    def function(self) -> ca.Function:
        """The law (3.10) as a casadi.Function ``dobc: (x_hat[n], w_r[(r+1)q]) -> u[m]`` (SX)."""
        x = ca.SX.sym("x_hat", self.model.n)
        w = ca.SX.sym("w_r", (self.r + 1) * self.model.q)
        u = ca.mtimes(ca.DM(self.Kx), x) + ca.mtimes(ca.DM(self.Kw_stacked), w)
        return ca.Function("dobc", [x, w], [u], ["x_hat", "w_r"], ["u"])

    def _continuous_only(self, what: str) -> None:
        if self.Ts is not None:
            raise DesignError(f"{what} is the continuous-time bound (3.16) of Thm 3.3.1; this "
                              f"is a sampled-data design (Ts = {self.Ts:g})")

    def mu(self) -> float:
        """mu = int_0^inf ||e^{Acl^T s} S Bw||_2 ds of (3.16) (computed once, then cached)."""
        self._continuous_only("mu")
        return self._mu

    @functools.cached_property
    def _mu(self) -> float:
        """mu of (3.16).

        Composite Simpson quadrature on 40 geometric panels spanning 1e-4 to 60 slowest time
        constants of Acl (the tail beyond is below e^{-60} relative), 256 intervals each; inside
        a panel the exponential is stepped by one ``expm`` of the panel's step (the integrand
        has kinks where singular values cross, so many small steps beat high-order rules).
        """
        X = self.S @ self.model.Bw
        AclT = self.Acl.T
        decay = float(np.min(-np.real(np.linalg.eigvals(self.Acl))))
        edges = np.concatenate([[0.0], np.geomspace(1e-4 / decay, 60.0 / decay, 40)])
        n_int = 256
        simpson = np.ones(n_int + 1)
        simpson[1:-1:2], simpson[2:-1:2] = 4.0, 2.0
        total = 0.0
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            h = (b - a) / n_int
            E = scipy.linalg.expm(AclT * h)
            norms = np.empty(n_int + 1)
            Y = X
            for k in range(n_int + 1):
                norms[k] = np.linalg.norm(Y, 2)
                if k < n_int:
                    Y = E @ Y
            X = Y  # e^{Acl^T b} S Bw: the start of the next panel
            total += h / 3.0 * float(simpson @ norms)
        return total

    def save(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write the design (its model, weights and computed gains) to ``path`` as a dobsym
        design file (versioned JSON with a digest); :func:`dobsym.load` reads it back, equal
        bit for bit, after checking that the gains are a design of the stored model.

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
        from .._persist import write_document
        from ._persist import encode_dobc

        return write_document(path, "dobc", encode_dobc(self), overwrite=overwrite)

    def truncation_bound(self, eps: float) -> float:
        """Bound (3.16) on ||O_r(t)|| when ||w^{(r+1)}|| <= eps:

        ``mu * ||Kv (-Acl^T)^{-(r+1)}||_2 * eps``.

        Parameters
        ----------
        eps : float
            The bound eps_{r+1} >= 0 on ||w^{(r+1)}(t)|| of Asm. 3.2 (units of w per time
            unit^(r+1)).

        Returns
        -------
        float
            The bound on ||O_r(t)||, in units of u. Continuous-time designs only
            (DesignError for a sampled-data design).
        """
        self._continuous_only("truncation_bound")
        eps_f = check_positive("eps", eps, allow_zero=True)
        lu = self._lu
        X = self.Kv.T.copy()  # (n, m); apply (-Acl^T)^{-T (r+1)} from the right via transposes
        # Kv (-Acl^T)^{-(r+1)} = ((-Acl)^{-(r+1)} Kv^T)^T
        for _ in range(self.r + 1):
            X = scipy.linalg.lu_solve(lu, X, trans=1)
        G = X.T
        return self.mu() * float(np.linalg.norm(G, 2)) * eps_f


def dobc(
    model: DisturbedModel,
    gamma: float,
    R: ArrayLike | None = None,
    *,
    r: int = 0,
    Ts: float | None = None,
    disturbance_bandwidth: float | None = None,
    reference: bool | ArrayLike | None = None,
) -> DOBC:
    """Design the optimal-approximating DOBC of Thm 3.3.1 (eqs. 3.2, 3.10, 3.12).

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (2.8).
    gamma : float
        Control weight gamma > 0 of the cost (2.9).
    R : (m, m) array_like, optional
        Symmetric positive definite control weight; identity by default. A scalar is accepted
        when m = 1.
    r : int
        Truncation order (number of disturbance derivatives fed forward, minus one).
    Ts : float, optional
        Sample time of the controller that will apply u through a ZOH: the sampled-data
        design (see :class:`DOBC`, ``Ts``): the gains minimize the continuous cost (2.9) over
        held inputs, a DARE for Kx and a Stein equation for K_w,i on the exactly discretized
        augmented model [x; w_r]; they tend to the continuous gains as Ts -> 0 (first order).
    disturbance_bandwidth : float, optional
        Declared bandwidth of the disturbance (rad per time unit). If it exceeds the design's
        ``convergence_bandwidth`` a :class:`RuntimeWarning` is issued: above that frequency the
        truncated series diverges and raising ``r`` makes the law worse.
    reference : True or (n_z, n_rho) array_like, optional
        Reference tracking: the cost (2.9) weighs ``z = Cz x - Sr rho`` for a reference rho
        known to the controller (Sec. 2.4), ``Sr = I`` for True (all of z tracks rho) or the
        given selection matrix. The design then carries ``Kr[0..r]`` (m, n_rho), the
        feedforward on rho, rho', ..., rho^(r): exact for a polynomial reference of degree
        <= r, like w. Zero steady-state z for constant rho and w holds when ``Cz`` restricted
        to ker A has full row rank (the plant integrates the tracked outputs); the conditions
        are derived in :mod:`dobsym._dobc_reference`.

    Returns
    -------
    DOBC

    Raises
    ------
    DesignError
        (A, Bu) not stabilizable or (A, Cz) not detectable (Assumption 3.1), naming the mode.
    ValueError
        gamma <= 0, R not symmetric positive definite, r not a non-negative integer, a
        reference selection matrix whose rows do not match z (ModelError).

    Examples
    --------
    The MAGLEV design of Sec. 3.5.2 (gamma = 0.1, R = 1, r = 2); the thesis prints
    Kx = [-60.58, 591.18, 40061] and Kw0 = [-0.098, 30.63, -529.13]:

    >>> import dobsym
    >>> case = dobsym.examples.maglev()
    >>> design = dobsym.dobc(case.model, gamma=0.1, R=1.0, r=2)
    >>> print(design.Kx.round(2))
    [[  -60.58   591.18 40061.27]]
    >>> print(design.Kw[0].round(3).tolist())
    [[-0.098, 30.628, -529.127]]
    >>> bool(design.are_residual < 1e-12)
    True

    Tracking a position reference on the double integrator x'' = u + w (z = position - rho):

    >>> G = dobsym.DisturbedModel([[0, 1], [0, 0]], [[0], [1]], [[0], [1]], Cz=[[1, 0]])
    >>> track = dobsym.dobc(G, gamma=1.0, r=1, reference=True)
    >>> print(track.Kr[0].round(6).tolist())  # = -Kx[0]: a constant rho is a shifted origin
    [[1.0]]

    See Also
    --------
    controller : The ESO-based controller (3.17) that applies the law.
    ESO : The high-order ESO whose estimates the law feeds forward.
    preview_control : The preview-optimal control (3.9) the DOBC approximates.
    rejection_gain : The classical rejection baseline (3.24).
    """
    from ._dobc_reference import check_reference

    g, R_, r_ = _check_dobc_inputs(model, gamma, R, r)
    Sr = check_reference(model, reference)
    A, Bu, Bw, Cz = model.A, model.Bu, model.Bw, model.Cz
    check_stabilizable(A, Bu, what="(A, Bu)")
    check_detectable(A, Cz, what="(A, Cz)")
    if Ts is not None:
        design = _sampled_dobc(model, g, R_, r_, check_positive("Ts", Ts), Sr)
        _warn_bandwidth(disturbance_bandwidth, design.convergence_bandwidth)
        return design

    gR = g * R_
    S, Kv, are_res = _solve_are(A, Bu, Cz.T @ Cz, gR)
    with np.errstate(over="ignore", invalid="ignore"):
        Kx = Kv @ S
        Acl = A + Bu @ Kx
    check_all_finite("dobc", S=S, Kx=Kx, Acl=Acl)
    eig = np.linalg.eigvals(Acl)
    if np.max(eig.real) >= 0:
        raise DesignError(
            f"the closed loop A + Bu Kx is not Hurwitz (max Re eig = {np.max(eig.real):.3g}); "
            "the ARE solution is not stabilizing"
        )
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        lu, Phi, Kw = _disturbance_gains(Acl, S, Bw, Kv, r_)
        K = np.hstack([Kx, Kv @ Phi])
    check_all_finite("dobc", Phi=Phi, **{f"Kw[{i}]": k for i, k in enumerate(Kw)}, K=K)
    Kr: tuple[np.ndarray, ...] = ()
    if Sr is not None:
        from ._dobc_reference import continuous_reference_gains

        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            Kr = continuous_reference_gains(lu, Cz, Sr, Kv, r_)
        check_all_finite("dobc", **{f"Kr[{i}]": k for i, k in enumerate(Kr)})
    bw = float(np.min(np.abs(eig)))
    for a in (R_, S, Kx, Kv, Acl, Phi, K, *Kw, *Kr, *(() if Sr is None else (Sr,))):
        a.flags.writeable = False
    design = DOBC(
        model=model,
        gamma=g,
        R=R_,
        r=r_,
        S=S,
        Kx=Kx,
        Kv=Kv,
        Acl=Acl,
        Phi=Phi,
        Kw=Kw,
        K=K,
        are_residual=are_res,
        convergence_bandwidth=bw,
        Sr=Sr,
        Kr=Kr,
        _lu=lu,
    )
    _warn_bandwidth(disturbance_bandwidth, bw)
    return design


def _warn_bandwidth(disturbance_bandwidth: float | None, bw: float) -> None:
    """RuntimeWarning (pointing at the caller of :func:`dobc`) when the declared disturbance
    bandwidth exceeds the convergence bandwidth of the design."""
    if disturbance_bandwidth is None:
        return
    dbw = check_positive("disturbance_bandwidth", disturbance_bandwidth, allow_zero=True)
    if dbw > bw:
        warnings.warn(
            f"the declared disturbance bandwidth {dbw:.4g} rad/unit exceeds the DOBC's "
            f"convergence bandwidth min|eig(Acl)| = {bw:.4g}: the series of Thm 3.3.1 "
            "diverges there and a larger r makes the law worse; lower gamma or r",
            RuntimeWarning,
            stacklevel=3,
        )


def _sampled_dobc(model: DisturbedModel, g: float, R_: np.ndarray, r: int, T: float,
                  Sr: np.ndarray | None = None) -> DOBC:
    """The sampled-data DOBC (:func:`dobsym._dobc_sampled.sampled_gains`) as a :class:`DOBC`,
    with the reference gains of :func:`dobsym._dobc_reference.sampled_reference_gains`."""
    from ._dobc_reference import sampled_reference_gains
    from ._dobc_sampled import sampled_gains

    sg = sampled_gains(model, g * R_, r, T)
    Kr: tuple[np.ndarray, ...] = ()
    if Sr is not None:
        Kr = sampled_reference_gains(model, g * R_, Sr, r, T, sg)
        check_all_finite("dobc", **{f"Kr[{i}]": k for i, k in enumerate(Kr)})
    q, m = model.q, model.m
    Kw = tuple(np.array(sg.Kw[:, i * q : (i + 1) * q]) for i in range(r + 1))
    Kv = -np.linalg.solve(sg.Rb, np.eye(m))
    Phi = -sg.Rb @ sg.Kw
    K = np.hstack([sg.Kx, sg.Kw])
    eig = np.linalg.eigvals(sg.Acl)
    bw = float(np.min(np.abs(np.log(eig)))) / T
    for a in (R_, sg.S, sg.Kx, Kv, sg.Acl, Phi, K, *Kw, *Kr, *(() if Sr is None else (Sr,))):
        a.flags.writeable = False
    return DOBC(model=model, gamma=g, R=R_, r=r, S=sg.S, Kx=sg.Kx, Kv=Kv, Acl=sg.Acl, Phi=Phi,
                Kw=Kw, K=K, are_residual=sg.dare_residual, convergence_bandwidth=bw, Ts=T,
                Sr=Sr, Kr=Kr)


def _check_dobc_inputs(model: DisturbedModel, gamma: float, R: ArrayLike | None,
                       r: int) -> tuple[float, np.ndarray, int]:
    """The checked (gamma, R, r) of :func:`dobc`: gamma finite and > 0, r a non-negative
    integer, R (identity by default) an m x m symmetric positive definite matrix,
    symmetrized; ModelError (or the checker's error) naming the argument otherwise."""
    check_instance("model", model, DisturbedModel)
    try:
        g = check_positive("gamma", gamma)
    except ModelError as exc:
        if "real number" in str(exc):  # a string, complex or array gamma
            raise ModelError(f"gamma must be a positive real number; got {gamma!r:.60}") \
                from None
        raise
    r_ = check_int("r", r)
    m = model.m
    if R is None:
        R_ = np.eye(m)
    else:
        if np.ndim(R) == 0 and m != 1:
            raise ModelError(f"a scalar R needs m = 1; this model has m = {m} inputs")
        R_ = as_matrix("R", R, rows=m, cols=m, rows_label=f"m = {m}")
    if not np.allclose(R_, R_.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(R_).max())):
        raise ModelError("R must be symmetric; got R - R^T != 0")
    R_ = 0.5 * (R_ + R_.T)
    try:
        np.linalg.cholesky(R_)
    except np.linalg.LinAlgError:
        lam_min = np.linalg.eigvalsh(R_)[0]
        raise ModelError(
            f"R must be positive definite; its smallest eigenvalue is {lam_min:.3g}"
        ) from None
    return g, R_, r_


def _are_residual(A: np.ndarray, Bu: np.ndarray, Kv: np.ndarray, Q: np.ndarray,
                  S_: np.ndarray) -> float:
    """Relative Frobenius residual of (3.2): ||res|| / (2||A^T S|| + ||S Bu Kv S|| + ||Q||)."""
    SBKS = S_ @ Bu @ Kv @ S_  # = -S Bu (gamma R)^{-1} Bu^T S
    res = A.T @ S_ + S_ @ A + SBKS + Q
    denom = (2 * np.linalg.norm(A.T @ S_, "fro") + np.linalg.norm(SBKS, "fro")
             + np.linalg.norm(Q, "fro"))
    return float(np.linalg.norm(res, "fro") / max(denom, np.finfo(float).tiny))


def _solve_are(A: np.ndarray, Bu: np.ndarray, Q: np.ndarray,
               gR: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The stabilizing solution S of the ARE (3.2) with Q = Cz^T Cz and weight gamma R, the gain
    Kv = -(gamma R)^{-1} Bu^T and the relative residual of (3.2) at S."""
    try:
        with np.errstate(all="ignore"):
            S = scipy.linalg.solve_continuous_are(A, Bu, Q, gR)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(f"the ARE (3.2) could not be solved: {exc}") from exc
    check_all_finite("the ARE (3.2)", S=S)
    S = 0.5 * (S + S.T)
    cho = scipy.linalg.cho_factor(gR)
    Kv = -scipy.linalg.cho_solve(cho, Bu.T)  # -(gamma R)^{-1} Bu^T

    # Refine by Newton-Kleinman steps (one Lyapunov solve each) while they reduce the residual:
    # the Schur/QZ solution of an ill-conditioned ARE can lose several digits.
    are_res = _are_residual(A, Bu, Kv, Q, S)
    for _ in range(3):
        if are_res < 1e-13:
            break
        Kx_ = Kv @ S
        try:
            with np.errstate(all="ignore"):
                S_new = scipy.linalg.solve_continuous_lyapunov(
                    (A + Bu @ Kx_).T, -(Q + Kx_.T @ gR @ Kx_))
        except (np.linalg.LinAlgError, ValueError):
            break
        S_new = 0.5 * (S_new + S_new.T)
        res_new = _are_residual(A, Bu, Kv, Q, S_new)
        if not np.isfinite(res_new) or res_new > 0.5 * are_res:
            break
        S, are_res = S_new, res_new
    return S, Kv, are_res


def _disturbance_gains(Acl: np.ndarray, S: np.ndarray, Bw: np.ndarray, Kv: np.ndarray,
                       r: int) -> tuple[tuple, np.ndarray, tuple[np.ndarray, ...]]:
    """The LU factors of -Acl^T, Phi of (3.12) and the gains Kw_i = Kv Phi_i of (3.10)-(3.11).

    (-Acl^T)^{-i} S Bw by one LU factorization and repeated solves, never an inverse."""
    lu = scipy.linalg.lu_factor(-Acl.T)
    blocks = []
    X = S @ Bw
    for _ in range(r + 1):
        X = scipy.linalg.lu_solve(lu, X)
        blocks.append(X)
    Phi = np.hstack(blocks)
    Kw = tuple(Kv @ b for b in blocks)
    return lu, Phi, Kw


def rejection_gain(model: DisturbedModel, Kx: ArrayLike, Theta: ArrayLike) -> np.ndarray:
    """Static disturbance-rejection gain of (3.24)/(3.29) (Yang et al. 2011; Li et al. 2012).

    ``K~w = -[Theta (A + Bu Kx)^{-1} Bu]^{-1} Theta (A + Bu Kx)^{-1} Bw`` rejects constant
    disturbances in the steady state of Theta x. Theta must have m rows (one per input) so that
    ``Theta (A + Bu Kx)^{-1} Bu`` is square.

    Parameters
    ----------
    model : DisturbedModel
        The disturbed model (2.8).
    Kx : array_like (m, n)
        A stabilizing state-feedback gain (A + Bu Kx Hurwitz), e.g. ``dobc(...).Kx``.
    Theta : array_like (m, n)
        The output combination Theta x whose steady state rejects constant disturbances.

    Returns
    -------
    ndarray (m, q)

    Raises
    ------
    DesignError
        A + Bu Kx not Hurwitz, or Theta (A + Bu Kx)^{-1} Bu singular.

    See Also
    --------
    dobc : The optimal-approximating DOBC of Thm 3.3.1, which the baseline is compared with.
    closed_loop : The closed loop of (A, Bu, Kx, Kw0) with an ESO.
    """
    check_instance("model", model, DisturbedModel)
    n, m = model.n, model.m
    Kx_ = as_matrix("Kx", Kx, rows=m, cols=n, rows_label=f"m = {m}", cols_label=f"n = {n}",
                    vector="row")
    Th = as_matrix("Theta", Theta, rows=m, cols=n, rows_label=f"m = {m}",
                   cols_label=f"n = {n}", vector="row")
    Acl = model.A + model.Bu @ Kx_
    if np.max(np.linalg.eigvals(Acl).real) >= 0:
        raise DesignError("A + Bu Kx must be Hurwitz for the rejection gain (3.24)")
    lu = scipy.linalg.lu_factor(Acl)
    Xu = Th @ scipy.linalg.lu_solve(lu, model.Bu)
    Xw = Th @ scipy.linalg.lu_solve(lu, model.Bw)
    if np.linalg.cond(Xu) > 1e12:
        raise DesignError("Theta (A + Bu Kx)^{-1} Bu is singular: Theta x cannot be steered by u")
    return -np.linalg.solve(Xu, Xw)


