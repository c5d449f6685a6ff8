"""The sampled-data analogue of Thm 3.3.1: the optimal DOBC for inputs held by a ZOH of period Ts.

The continuous cost (2.9), ``J = int z'z + gamma u'Ru dt``, is minimized over inputs that are
constant on each period [t_k, t_k + Ts) — the control the sampled controller actually applies.
For a disturbance that is a polynomial of degree <= r, ``w_r = [w; w'; ...; w^(r)]`` obeys the
exosystem ``w_r' = A_w w_r`` (A_w the block shift Upsilon of (3.18)), exactly, so the augmented
state ``xi = [x; w_r]`` is an LTI system and everything discretizes exactly (Van Loan,
:func:`dobsym._linalg.cost_exponential`): with u held,

    xi_{k+1} = Phi xi_k + Gamma u_k,
    int_{t_k}^{t_k+Ts} (z'z + gamma u'Ru) dt = [xi_k; u_k]' [[Q_d, N_d], [N_d', R_d]] [xi_k; u_k].

Blocks: ``Phi = [[Ad, Adw], [0, Aw_d]]`` (Aw_d = e^{A_w Ts}, unipotent), ``Gamma = [Bd; 0]``. The
optimal control is ``u_k = Kx x_k + Kw w_r(t_k)`` with the cost-to-go ``x'Sx + 2 x'X w_r + ...``:

* ``S`` solves the DARE with cross term (Ad, Bd, Q_xx, N_x, R_d); ``Kx = -Rb^{-1} (Bd'S Ad +
  N_x')``, ``Rb = R_d + Bd'S Bd``; ``Acl_d = Ad + Bd Kx`` is Schur;
* ``X`` solves the Stein (discrete Sylvester) equation ``X - Acl_d' X Aw_d = Q_xw + Ad'S Adw +
  Kx'(N_w' + Bd'S Adw)`` — the sampled analogue of the Sylvester equation
  ``Acl' X + X A_w + S Bw E = 0`` whose solution is Thm 3.3.1's Phi (3.12) — solved block by
  block (Aw_d is block upper triangular with identity blocks), one LU of ``I - Acl_d'``;
* ``Kw = -Rb^{-1} (N_w' + Bd'S Adw + Bd'X Aw_d)``, split into ``Kw[i]`` on ``w^(i)(t_k)``.

For w a polynomial of degree <= r this is the exact preview-optimal sampled-data control; for
other disturbances it is the truncation with w's derivatives at t_k, as (3.10) is in continuous
time. As Ts -> 0 the gains tend to those of Thm 3.3.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .._linalg import cost_exponential
from ..errors import DesignError
from ..model import DisturbedModel

__all__ = ["SampledGains", "sampled_gains"]


@dataclass(frozen=True, eq=False)
class SampledGains:
    """The sampled-data DOBC (see the module docstring).

    ``S`` (n, n) the DARE solution; ``Kx`` (m, n); ``Kw`` (m, (r+1) q) on w_r(t_k); ``X``
    (n, (r+1) q) the Stein solution; ``Acl`` = Ad + Bd Kx (discrete, Schur); ``Rb`` =
    R_d + Bd' S Bd; ``dare_residual`` the relative residual of the DARE at S.
    """

    S: np.ndarray
    Kx: np.ndarray
    Kw: np.ndarray
    X: np.ndarray
    Acl: np.ndarray
    Rb: np.ndarray
    dare_residual: float
    Ts: float


def discretized_problem(model: DisturbedModel, gR: np.ndarray, r: int, Ts: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Phi, Gamma, W): the exact ZOH discretization of [x; w_r] and the cost weight W of
    [xi; u] over one period."""
    n, m, q = model.n, model.m, model.q
    nw = (r + 1) * q
    nxi = n + nw
    H = np.zeros((nxi + m, nxi + m))
    H[:n, :n] = model.A
    H[:n, n : n + q] = model.Bw
    H[n : n + r * q, n + q : nxi] = np.eye(r * q)  # the block shift A_w
    H[:n, nxi:] = model.Bu
    Qbar = np.zeros_like(H)
    Qbar[:n, :n] = model.Cz.T @ model.Cz
    Qbar[nxi:, nxi:] = gR
    E, W = cost_exponential(H * Ts, Qbar * Ts)
    return E[:nxi, :nxi], E[:nxi, nxi:], W


def _stein_blocks(Acl: np.ndarray, C0: np.ndarray, q: int, r: int, Ts: float) -> np.ndarray:
    """X - Acl' X Aw_d = C0 with Aw_d = e^{A_w Ts}: block j of X Aw_d is
    sum_{i <= j} X_i Ts^{j-i} / (j-i)!, so (I - Acl') X_j = C0_j + Acl' sum_{i<j} (...)."""
    n = Acl.shape[0]
    lu = scipy.linalg.lu_factor(np.eye(n) - Acl.T)
    X = np.zeros_like(C0)
    for j in range(r + 1):
        rhs = C0[:, j * q : (j + 1) * q].copy()
        for i in range(j):
            rhs += Acl.T @ X[:, i * q : (i + 1) * q] * (Ts ** (j - i) / math.factorial(j - i))
        X[:, j * q : (j + 1) * q] = scipy.linalg.lu_solve(lu, rhs)
    return X


def _dare_residual(Ad: np.ndarray, Bd: np.ndarray, Qxx: np.ndarray, Nx: np.ndarray,
                   Rd: np.ndarray, S: np.ndarray) -> float:
    """Relative Frobenius residual of the DARE at S: ||Ad'S Ad - S - G Rb^{-1} G' + Qxx|| /
    max(||S||, ||Qxx||), G = Ad'S Bd + Nx, Rb = Rd + Bd'S Bd."""
    G = Ad.T @ S @ Bd + Nx
    res = Ad.T @ S @ Ad - S - G @ np.linalg.solve(Rd + Bd.T @ S @ Bd, G.T) + Qxx
    scale = max(float(np.linalg.norm(S)), float(np.linalg.norm(Qxx)), 1e-300)
    return float(np.linalg.norm(res) / scale)


def _stein(Acl: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """X with ``Acl' X Acl - X + Q = 0`` (Acl Schur): Bartels-Stewart on the complex Schur form
    Acl = U T U^H, column by column of Y = U^H X U, ``(T_jj T^H - I) Y_j = -Q~_j - T^H sum_{k<j}
    Y_k T_kj`` (lower triangular); accurate for eigenvalues near the unit circle, where
    scipy's bilinear ``solve_discrete_lyapunov`` loses digits."""
    T, U = scipy.linalg.schur(Acl.astype(complex), output="complex")
    TH = T.conj().T
    Qt = U.conj().T @ Q @ U
    n = T.shape[0]
    Y = np.zeros((n, n), dtype=complex)
    eye = np.eye(n)
    for j in range(n):
        rhs = -Qt[:, j] - TH @ (Y[:, :j] @ T[:j, j])
        Y[:, j] = scipy.linalg.solve_triangular(T[j, j] * TH - eye, rhs, lower=True)
    X = (U @ Y @ U.conj().T).real
    return 0.5 * (X + X.T)


def _refine(Ad: np.ndarray, Bd: np.ndarray, Qxx: np.ndarray, Nx: np.ndarray, Rd: np.ndarray,
            S: np.ndarray) -> tuple[np.ndarray, float]:
    """Newton-Hewer steps (one Stein solve each: the cost of the current policy) while they
    halve the DARE residual, as the continuous design refines its ARE: the Schur solution of
    an ill-conditioned DARE can lose several digits (4.6e-7 at n = 200 in
    benchmarks/bench_sampled.py; one step brings it to 8e-11)."""
    res = _dare_residual(Ad, Bd, Qxx, Nx, Rd, S)
    for _ in range(3):
        if res < 1e-13:
            break
        try:
            with np.errstate(all="ignore"):
                Kx = -np.linalg.solve(Rd + Bd.T @ S @ Bd, Bd.T @ S @ Ad + Nx.T)
                QK = Qxx + Nx @ Kx + Kx.T @ Nx.T + Kx.T @ Rd @ Kx
                S_new = _stein(Ad + Bd @ Kx, 0.5 * (QK + QK.T))
            res_new = _dare_residual(Ad, Bd, Qxx, Nx, Rd, S_new)
        except (ValueError, np.linalg.LinAlgError):
            break
        if not np.isfinite(res_new) or res_new > 0.5 * res:
            break
        S, res = S_new, res_new
    return S, res


def sampled_gains(model: DisturbedModel, gR: np.ndarray, r: int, Ts: float) -> SampledGains:
    """The sampled-data DOBC for ``gR = gamma R`` (validated inputs; see the module docstring).

    Raises DesignError when the DARE has no stabilizing solution at this Ts (e.g. a sampling
    rate that makes the pair (Ad, Bd) lose stabilizability) or a result is not finite.
    """
    n, q = model.n, model.q
    Phi, Gamma, W = discretized_problem(model, gR, r, Ts)
    nxi = Phi.shape[0]
    Ad, Adw, Awd = Phi[:n, :n], Phi[:n, n:], Phi[n:, n:]
    Bd = Gamma[:n]
    Qxx, Qxw = W[:n, :n], W[:n, n:nxi]
    Nx, Nw = W[:n, nxi:], W[n:nxi, nxi:]
    Rd = W[nxi:, nxi:]
    try:
        S = scipy.linalg.solve_discrete_are(Ad, Bd, Qxx, Rd, s=Nx)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f"the sampled-data DARE at Ts = {Ts:g} has no stabilizing solution "
                          f"({exc}): the held-input pair (Ad, Bd) is not stabilizable or the "
                          "cost is degenerate at this sample time") from None
    S, dare_res = _refine(Ad, Bd, Qxx, Nx, Rd, 0.5 * (S + S.T))
    Rb = Rd + Bd.T @ S @ Bd
    Kx = -np.linalg.solve(Rb, Bd.T @ S @ Ad + Nx.T)
    Acl = Ad + Bd @ Kx
    rho = float(np.max(np.abs(np.linalg.eigvals(Acl)))) if n else 0.0
    if not rho < 1.0:
        raise DesignError(f"the sampled-data closed loop Ad + Bd Kx is not Schur at Ts = {Ts:g} "
                          f"(spectral radius {rho:.6g})")
    C0 = Qxw + Ad.T @ S @ Adw + Kx.T @ (Nw.T + Bd.T @ S @ Adw)
    X = _stein_blocks(Acl, C0, q, r, Ts)
    Kw = -np.linalg.solve(Rb, Nw.T + Bd.T @ S @ Adw + Bd.T @ X @ Awd)
    for name, v in (("S", S), ("Kx", Kx), ("Kw", Kw), ("X", X)):
        if not np.all(np.isfinite(v)):
            raise DesignError(f"the sampled-data DOBC at Ts = {Ts:g}: {name} is not finite")
    return SampledGains(S=S, Kx=Kx, Kw=Kw, X=X, Acl=Acl, Rb=Rb,
                        dare_residual=dare_res, Ts=float(Ts))
