"""The design space of :func:`dobsym.tune`: the parameters theta and the controller they give.

theta maps to the matrices of the sampled ESO + DOBC controller symbolically (CasADi MX), so
that the closed loop built on them can be differentiated:

* ``log_gamma``: gamma = gamma_0 e^theta in the sampled-data DOBC (:mod:`dobsym._dobc_sampled`):
  the cost weights of one period are linear in gamma (Van Loan, computed once), the DARE is
  solved by a CasADi rootfinder (Newton on its residual in the symmetric unknowns, started at
  the numeric solution at theta_0) and differentiated by its implicit function (the Newton
  Jacobian is ``dS -> Acl' dS Acl - dS``, a Stein operator, invertible since Acl is Schur);
  Kx and the Stein solution X (block by block, as the numeric design) follow by linear solves;
* ``log_q[j]``: a Kalman ESO (:func:`dobsym._discrete_eso.kalman_gain`) with
  ``Q_w = D Q_w0 D``, ``D = diag(e^{theta_j / 2})``: the sampled noise covariance is linear in
  the entries of Q_w (Van Loan per basis matrix), the filter DARE is the same rootfinder;
  or ``log_L[b]``: row block b of a given discrete gain L_0 (x, w, w', ..., w^(r)) scaled by
  e^theta_b;
* ``Kw_scale[i]``: K_w,i multiplied by theta_i (1 at theta_0).

:meth:`DesignSpace.controller` builds the same design by the ordinary numeric path
(:func:`dobsym.dobc`, :meth:`dobsym.ESO.kalman`, :func:`dobsym.controller` with ``certify``),
which is what :func:`dobsym.tune` returns and re-checks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._linalg import expm
from .._validation import as_matrix, check_choice, check_instance, check_int, check_positive
from ..controllers import Controller, controller, limits
from ..errors import ModelError, OptionError
from ..feedback import discretized_problem, dobc
from ..model import DisturbedModel
from ..observer import ESO, ObserverGain, augmented_zoh, check_form

__all__ = ["DesignSpace", "design_space"]

_KINDS = ("gamma", "observer", "Kw")


def _sym_index(n: int) -> list[tuple[int, int]]:
    return [(i, j) for i in range(n) for j in range(i, n)]


def _from_sym(s: Any, n: int) -> Any:
    """The symmetric n x n MX of its upper-triangle entries ``s``."""
    idx = _sym_index(n)
    rows: list[list[Any]] = [[0] * n for _ in range(n)]
    for k, (i, j) in enumerate(idx):
        rows[i][j] = rows[j][i] = s[k]
    return ca.vertcat(*[ca.horzcat(*r) for r in rows])


def dare_symbolic(A: np.ndarray, B: np.ndarray, Q: Any, R: Any, N: Any, S0: np.ndarray,
                  name: str) -> Any:
    """The stabilizing solution S of ``A'SA - S - G Rb^{-1} G' + Q = 0``, ``G = A'SB + N``,
    ``Rb = R + B'SB``, as an MX of the MX weights (Q, R, N): a Newton rootfinder on the scaled
    upper-triangle unknowns started at the numeric solution ``S0`` (see the module
    docstring); differentiable by CasADi's implicit-function sensitivities."""
    n, m = B.shape
    # S = D Sn D with D = diag(sqrt|S0_ii|): unknowns and residual of order one entry by entry
    # (an ESO's covariance spans many decades: a common scale would leave the small entries
    # converged only to the tolerance times the largest)
    dg = np.sqrt(np.maximum(np.abs(np.diag(S0)), 1e-300 + 1e-12 * np.abs(np.diag(S0)).max()))
    D, Di = ca.DM(np.diag(dg)), ca.DM(np.diag(1.0 / dg))
    nsym = n * (n + 1) // 2
    s = ca.SX.sym("s", nsym)
    Qs, Rs, Ns = ca.SX.sym("Q", n, n), ca.SX.sym("R", m, m), ca.SX.sym("N", n, m)
    S = ca.mtimes([D, _from_sym(s, n), D])
    Ad, Bd = ca.DM(A), ca.DM(B)
    G = ca.mtimes([Ad.T, S, Bd]) + Ns
    res = ca.mtimes([Ad.T, S, Ad]) - S - ca.mtimes(G, ca.solve(Rs + ca.mtimes([Bd.T, S, Bd]),
                                                             G.T)) + Qs
    res = ca.mtimes([Di, res, Di])
    res_u = ca.vertcat(*[res[i, j] for i, j in _sym_index(n)])
    par = ca.vertcat(ca.vec(Qs), ca.vec(Rs), ca.vec(Ns))
    F = ca.Function(f"{name}_residual", [s, par], [res_u])
    rf = ca.rootfinder(f"{name}_solve", "newton", F,
                       {"abstol": 1e-15, "abstolStep": 1e-15, "max_iter": 60,
                        "error_on_fail": False})
    s0 = np.array([S0[i, j] / (dg[i] * dg[j]) for i, j in _sym_index(n)])
    sol = rf(ca.DM(s0), ca.vertcat(ca.vec(Q), ca.vec(R), ca.vec(N)))
    return ca.mtimes([D, _from_sym(sol, n), D])


@dataclass(frozen=True, eq=False)
class DesignSpace:
    """What :func:`dobsym.tune` may change, and the controller each theta gives.

    Built by :func:`dobsym.design_space` (see there for the parameters). ``names`` are the
    entries of theta in order, ``theta0`` the start (the given design), ``lower``/``upper``
    the bounds; ``observer_kind`` is ``"kalman"`` or ``"scale"``.
    """

    model: DisturbedModel
    eso: ESO
    r: int
    Ts: float
    gamma: float
    R: np.ndarray
    form: str
    observer_kind: str
    tune: tuple[str, ...]
    names: tuple[str, ...]
    theta0: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    L0: np.ndarray | None = None
    Q_w: np.ndarray | None = None
    R_v: np.ndarray | None = None
    Q_x: np.ndarray | None = None
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def size(self) -> int:
        return len(self.names)

    def _parts(self, theta: Any) -> dict[str, Any]:
        """theta split by kind (numbers or MX), with the fixed values where not tuned."""
        out: dict[str, Any] = {"gamma": None, "observer": None, "Kw": None}
        sizes = {"gamma": 1, "Kw": self.r + 1,
                 "observer": self.model.q if self.observer_kind == "kalman" else self.r + 2}
        k = 0
        for kind in _KINDS:
            if kind not in self.tune:
                continue
            size = sizes[kind]
            out[kind] = theta[k:k + size]
            k += size
        return out

    # --- numeric: the ordinary dobsym path -----------------------------------------------

    def values(self, theta: ArrayLike) -> dict[str, Any]:
        """gamma, the observer parameters and the K_w scalings of a numeric theta.

        Parameters
        ----------
        theta : array_like (size,)
            The design parameters, in the order of ``names``.

        Returns
        -------
        dict
            ``gamma`` (float), ``Kw_scale`` (ndarray (r+1,)) and ``observer`` (the observer
            parameters, zero where not tuned).
        """
        th = np.asarray(theta, dtype=float).reshape(-1)
        if th.size != self.size:
            raise ModelError(f"theta must have {self.size} entries ({', '.join(self.names)}); "
                             f"got {th.size}")
        parts = self._parts(th)
        q, r = self.model.q, self.r
        gamma = self.gamma * math.exp(float(parts["gamma"][0])) if "gamma" in self.tune \
            else self.gamma
        scal = np.ones(r + 1) if parts["Kw"] is None else np.asarray(parts["Kw"])
        obs = np.zeros(q if self.observer_kind == "kalman" else r + 2) \
            if parts["observer"] is None else np.asarray(parts["observer"])
        return {"gamma": gamma, "Kw_scale": scal, "observer": obs}

    def gain(self, theta: ArrayLike) -> ObserverGain | np.ndarray:
        """The ESO gain of theta by the ordinary path (a continuous gain L for the ZOH-sampled
        continuous ESO, ``form="zoh"``; else a discrete :class:`ObserverGain`).

        Parameters
        ----------
        theta : array_like (size,)
            The design parameters, in the order of ``names``.
        """
        obs = self.values(theta)["observer"]
        if self.observer_kind == "kalman":
            D = np.diag(np.exp(0.5 * obs))
            assert self.Q_w is not None and self.R_v is not None
            return self.eso.kalman(D @ self.Q_w @ D, self.R_v, Ts=self.Ts, Q_x=self.Q_x,
                                   form=self.form)  # type: ignore[arg-type]
        assert self.L0 is not None
        L = _block_scale(self.L0, np.exp(obs), self.model.n, self.model.q)
        if self.form == "zoh":
            return L
        Phi_a, _ = augmented_zoh(self.eso, self.Ts)
        E = Phi_a - L @ self.eso.C if self.form == "predictor" else \
            (np.eye(self.eso.l) - L @ self.eso.C) @ Phi_a
        return ObserverGain(L=L, eigenvalues=np.linalg.eigvals(E), requested=None,
                            method="given", Ts=self.Ts, form=self.form)

    def gains(self, theta: ArrayLike) -> np.ndarray:
        """K = [Kx, s_0 K_w,0, ..., s_r K_w,r] of theta by :func:`dobsym.dobc` (sampled).

        Parameters
        ----------
        theta : array_like (size,)
            The design parameters, in the order of ``names``.

        Returns
        -------
        ndarray (m, l)
        """
        v = self.values(theta)
        d = dobc(self.model, v["gamma"], self.R, r=self.r, Ts=self.Ts)
        q = self.model.q
        return np.hstack([d.Kx, *[v["Kw_scale"][i] * d.Kw[i] for i in range(self.r + 1)]]) \
            if q else np.array(d.Kx)

    def controller(self, theta: ArrayLike, *, certify: bool = True) -> Controller:
        """The controller of theta built by the ordinary numeric path (``certify``: the sampled
        loop of the design model is checked, DesignError if unstable).

        Parameters
        ----------
        theta : array_like (size,)
            The design parameters, in the order of ``names``.
        certify : bool
            Certify the sampled loop of the design model (default True).
        """
        return controller(self.gains(theta), self.eso, self.gain(theta), Ts=self.Ts,
                          u_min=self.u_min, u_max=self.u_max, certify=certify)

    # --- symbolic --------------------------------------------------------------------------

    def matrices(self, theta: Any) -> dict[str, Any]:
        """MX matrices of the controller step for the MX ``theta``: ``Phi``, ``Gamma_u``,
        ``Gamma_1``, ``Gamma_2`` (the discrete ESO's causal step) and ``K``.

        Parameters
        ----------
        theta : casadi.MX (size,)
            The design parameters as a symbol (or an MX expression), in the order of
            ``names``.
        """
        parts = self._parts(theta)
        K = self._gain_mx(parts["gamma"], parts["Kw"])
        L = self._observer_mx(parts["observer"])
        if self.form == "zoh":
            return {**self._zoh_mx(L), "K": K}
        Phi_a, Gamma_a = augmented_zoh(self.eso, self.Ts)
        C = ca.DM(self.eso.C)
        if self.form == "predictor":
            return {"Phi": ca.DM(Phi_a) - ca.mtimes(L, C), "Gamma_u": ca.DM(Gamma_a),
                    "Gamma_1": L, "Gamma_2": ca.MX.zeros(*L.shape), "K": K}
        IKC = ca.DM.eye(self.eso.l) - ca.mtimes(L, C)
        return {"Phi": ca.mtimes(IKC, ca.DM(Phi_a)), "Gamma_u": ca.mtimes(IKC, ca.DM(Gamma_a)),
                "Gamma_1": L, "Gamma_2": L, "K": K}

    def _zoh_mx(self, L: Any) -> dict[str, Any]:
        """The continuous ESO of gain L sampled with y and u held (:meth:`dobsym.ESO.discretize`,
        ``"zoh"``): ``[[Phi, Gamma_u, Gamma_1], [0, I]] = exp([[A - L C, Bu, L], [0, 0]] Ts)``
        by scaling and squaring of a degree-16 Taylor polynomial (the number of squarings
        fixed from the largest L the bounds allow, ||M|| / 2^s <= 1/2: truncation below
        1e-19 relative)."""
        eso, l, m, p = self.eso, self.eso.l, self.eso.m, self.eso.p
        A, C, Bu = ca.DM(eso.A), ca.DM(eso.C), ca.DM(eso.Bu)
        top = ca.horzcat(A - ca.mtimes(L, C), Bu, L) * self.Ts
        M = ca.vertcat(top, ca.MX.zeros(m + p, l + m + p))
        assert self.L0 is not None
        big = (np.abs(eso.A).sum(axis=1).max() + np.abs(eso.Bu).sum(axis=1).max()
               + float(np.exp(max([u for nm, u in zip(self.names, self.upper, strict=True)
                                   if nm.startswith("log_L")], default=0.0)))
               * np.abs(self.L0).sum(axis=1).max()
               * (1.0 + np.abs(eso.C).sum(axis=0).max())) * self.Ts
        s = max(0, int(math.ceil(math.log2(max(big, 1e-300) / 0.5))))
        X = M / 2.0 ** s
        E: Any = ca.DM.eye(l + m + p)
        term: Any = ca.DM.eye(l + m + p)
        for k in range(1, 17):
            term = ca.mtimes(term, X) / k
            E = E + term
        for _ in range(s):
            E = ca.mtimes(E, E)
        return {"Phi": E[:l, :l], "Gamma_u": E[:l, l:l + m], "Gamma_1": E[:l, l + m:],
                "Gamma_2": ca.MX.zeros(l, p)}

    def _gain_mx(self, th_gamma: Any, th_kw: Any) -> Any:
        """K of the sampled DOBC (:func:`dobsym._dobc_sampled.sampled_gains`) in MX."""
        model, r, Ts = self.model, self.r, self.Ts
        n, q = model.n, model.q
        c = self._cache
        if "W0" not in c:  # W is linear in gamma: W = W0 + gamma W1
            Phi, Gam, W0 = discretized_problem(model, 0.0 * self.R, r, Ts)
            _, _, Wg = discretized_problem(model, self.R, r, Ts)
            c.update(Phi=Phi, Gam=Gam, W0=W0, W1=Wg - W0,
                     S0=dobc(model, self.gamma, self.R, r=r, Ts=Ts).S)
        g = self.gamma * ca.exp(th_gamma[0]) if "gamma" in self.tune else self.gamma
        Phi, Gam = c["Phi"], c["Gam"]
        W = ca.DM(c["W0"]) + g * ca.DM(c["W1"])
        nxi = Phi.shape[0]
        Ad, Adw, Awd, Bd = Phi[:n, :n], Phi[:n, n:], Phi[n:, n:], Gam[:n]
        Qxx, Qxw, Nx, Nw, Rd = W[:n, :n], W[:n, n:nxi], W[:n, nxi:], W[n:nxi, nxi:], W[nxi:, nxi:]
        S = dare_symbolic(Ad, Bd, Qxx, Rd, Nx, c["S0"], "dobc_dare")
        Rb = Rd + ca.mtimes([ca.DM(Bd).T, S, ca.DM(Bd)])
        Kx = -ca.solve(Rb, ca.mtimes([ca.DM(Bd).T, S, ca.DM(Ad)]) + Nx.T)
        if not q:
            return Kx
        Acl = ca.DM(Ad) + ca.mtimes(ca.DM(Bd), Kx)
        C0 = Qxw + ca.mtimes([ca.DM(Ad).T, S, ca.DM(Adw)]) + ca.mtimes(
            Kx.T, Nw.T + ca.mtimes([ca.DM(Bd).T, S, ca.DM(Adw)]))
        IA = ca.DM.eye(n) - Acl.T
        blocks: list[Any] = []
        for j in range(r + 1):  # the Stein equation block by block (_stein_blocks)
            rhs = C0[:, j * q:(j + 1) * q]
            for i in range(j):
                rhs = rhs + ca.mtimes(Acl.T, blocks[i]) * (Ts ** (j - i) / math.factorial(j - i))
            blocks.append(ca.solve(IA, rhs))
        X = ca.horzcat(*blocks)
        Kw = -ca.solve(Rb, Nw.T + ca.mtimes([ca.DM(Bd).T, S, ca.DM(Adw)])
                       + ca.mtimes([ca.DM(Bd).T, X, ca.DM(Awd)]))
        cols = [Kx]
        for i in range(r + 1):
            s_i = th_kw[i] if th_kw is not None else 1.0
            cols.append(s_i * Kw[:, i * q:(i + 1) * q])
        return ca.horzcat(*cols)

    def _observer_mx(self, th: Any) -> Any:
        """The discrete ESO gain L in MX (Kalman through the filter DARE, or scaled L_0)."""
        eso, Ts = self.eso, self.Ts
        if self.observer_kind == "scale":
            assert self.L0 is not None
            if th is None:
                return ca.MX(ca.DM(self.L0))
            n, q, r = self.model.n, self.model.q, self.r
            rows = [ca.exp(th[0]) * ca.DM(self.L0[:n])]
            rows += [ca.exp(th[1 + i]) * ca.DM(self.L0[n + i * q:n + (i + 1) * q])
                     for i in range(r + 1)]
            return ca.vertcat(*rows)
        c = self._cache
        assert self.Q_w is not None and self.R_v is not None
        if "Qd_basis" not in c:
            basis0, Qd_x0 = _noise_basis(eso, self.Q_w, self.Q_x, Ts)
            Qd0 = Qd_x0 + sum(self.Q_w[i, j] * B for (i, j), B in basis0.items())
            c["Qd_basis"] = (basis0, Qd_x0)
            c["P0"] = _filter_P(eso, Qd0, self.R_v, Ts)
        basis, Qd_x = c["Qd_basis"]
        d = ca.MX.ones(eso.q) if th is None else ca.exp(0.5 * th)
        Qd = ca.MX(ca.DM(Qd_x))
        for (i, j), Bij in basis.items():
            Qd = Qd + self.Q_w[i, j] * d[i] * d[j] * ca.DM(Bij)
        Phi_a, _ = augmented_zoh(eso, Ts)
        C = eso.C
        P = dare_symbolic(Phi_a.T, C.T, Qd, ca.DM(self.R_v), ca.DM.zeros(eso.l, eso.p),
                          c["P0"], "eso_dare")
        CP = ca.mtimes(ca.DM(C), P)
        Lc = ca.solve(ca.mtimes(CP, ca.DM(C).T) + ca.DM(self.R_v), CP).T
        return Lc if self.form == "current" else ca.mtimes(ca.DM(Phi_a), Lc)

    def loop_matrix(self, mats: Mapping[str, Any]) -> Any:
        """The sampled loop of the design model on [x; zeta; u_prev] (MX; as
        :meth:`dobsym.SampledController.sampled_loop` for a plant without delay).

        Parameters
        ----------
        mats : mapping of str to casadi.MX
            The controller matrices of :meth:`matrices`: ``Phi``, ``Gamma_u``, ``Gamma_1``,
            ``Gamma_2`` and ``K``.
        """
        model = self.model
        Ad, Bd = (ca.DM(a) for a in _zoh_plant(model, self.Ts))
        Cy = ca.DM(model.Cy)
        Phi, Gu, G1, G2, K = (mats[k] for k in ("Phi", "Gamma_u", "Gamma_1", "Gamma_2", "K"))
        Ux, Ue, Uu = ca.mtimes([K, G2, Cy]), K, ca.mtimes(K, Gu)
        row_x = ca.horzcat(Ad + ca.mtimes(Bd, Ux), ca.mtimes(Bd, Ue), ca.mtimes(Bd, Uu))
        row_e = ca.horzcat(ca.mtimes(ca.mtimes(Phi, G2) + G1 - G2, Cy), Phi, ca.mtimes(Phi, Gu))
        return ca.vertcat(row_x, row_e, ca.horzcat(Ux, Ue, Uu))


def _zoh_plant(model: DisturbedModel, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    from .._linalg import zoh

    return zoh(model.A, model.Bu, Ts, what="the sampled plant")


def _block_scale(L0: np.ndarray, s: np.ndarray, n: int, q: int) -> np.ndarray:
    L = np.array(L0, dtype=float)
    L[:n] *= s[0]
    for i in range(s.size - 1):
        L[n + i * q:n + (i + 1) * q] *= s[1 + i]
    return L


def _noise_basis(eso: ESO, Q_w: np.ndarray, Q_x: np.ndarray | None, Ts: float
                 ) -> tuple[dict[tuple[int, int], np.ndarray], np.ndarray]:
    """The sampled noise covariance is linear in W = G Q_w G' (+ Q_x): Q_d(W) for the basis of
    Q_w's entries (i, j) (E_ij + E_ji over 2 off the diagonal) and for Q_x (Van Loan, as
    :func:`dobsym._discrete_eso.kalman_gain`)."""
    l, q, n = eso.l, eso.q, eso.n
    A = eso.A

    def qd(W: np.ndarray) -> np.ndarray:
        M = np.zeros((2 * l, 2 * l))
        M[:l, :l], M[:l, l:], M[l:, l:] = -A * Ts, W * Ts, A.T * Ts
        E = expm(M, what="the sampled noise covariance")
        Qd = E[l:, l:].T @ E[:l, l:]
        return 0.5 * (Qd + Qd.T)

    basis = {}
    for i in range(q):
        for j in range(q):
            if Q_w[i, j] == 0.0:
                continue
            Eij = np.zeros((q, q))
            Eij[i, j] = 1.0
            W = eso.Bw @ Eij @ eso.Bw.T
            basis[(i, j)] = qd(0.5 * (W + W.T))
    Wx = np.zeros((l, l))
    if Q_x is not None:
        Wx[:n, :n] = Q_x
    return basis, qd(Wx)


def _filter_P(eso: ESO, Qd: np.ndarray, R_v: np.ndarray, Ts: float) -> np.ndarray:
    """The a-priori covariance P of the Kalman ESO (the rootfinder's start), by scipy."""
    Phi_a, _ = augmented_zoh(eso, Ts)
    return np.asarray(scipy.linalg.solve_discrete_are(Phi_a.T, eso.C.T, Qd, R_v))


def design_space(
    model: DisturbedModel,
    *,
    r: int,
    Ts: float,
    gamma: float,
    observer: ObserverGain | np.ndarray | Mapping[str, ArrayLike],
    R: ArrayLike | None = None,
    tune: tuple[str, ...] = _KINDS,
    form: str = "current",
    u_min: ArrayLike | None = None,
    u_max: ArrayLike | None = None,
    gamma_range: float = 100.0,
    observer_range: float = 1e4,
    Kw_range: tuple[float, float] = (0.0, 2.0),
) -> DesignSpace:
    """The parameters that :func:`dobsym.tune` changes in a sampled ESO + DOBC design.

    The design at theta_0 is the sampled-data DOBC (:func:`dobsym.dobc` with ``Ts``, cost
    (2.9) with ``gamma``, ``R``; Thm 3.3.1 for held inputs) with the discrete ESO (3.17a).

    Parameters
    ----------
    model : DisturbedModel
    r : int
        The ESO and DOBC order.
    Ts : float
        The sample time.
    gamma : float
        gamma_0 of (2.9) at theta_0 (tuned as ``log_gamma``: gamma = gamma_0 e^theta).
    observer : ObserverGain, ndarray or mapping
        A continuous ESO gain (sampled with y held, ``"zoh"``, as :func:`dobsym.controller`
        does) or a discrete one (``ESO.place(..., Ts=)``), tuned as ``log_L[b]`` (the row
        blocks x, w, w', ... of L scaled by e^theta_b); or ``{"Q_w": ..., "R_v": ...,
        "Q_x": ...}`` (``Q_x`` optional): the Kalman ESO of :meth:`dobsym.ESO.kalman`,
        tuned as ``log_q[j]`` (Q_w = D Q_w D, D = diag(e^{theta_j / 2})).
    R : array_like (m, m), optional
        R of (2.9) (identity by default).
    tune : tuple of {"gamma", "observer", "Kw"}
        The kinds of parameters that are tuned (``Kw``: the scalings ``Kw_scale[i]`` of K_w,i).
    form : {"current", "predictor"}
        The discrete ESO's form (a given gain brings its own).
    u_min, u_max : array_like, optional
        Controller limits (model coordinates), in the loop.
    gamma_range, observer_range : float
        Bounds: gamma within gamma_0 / gamma_range .. gamma_0 gamma_range; the Kalman ratios
        within 1 / observer_range .. observer_range (the L blocks within the square root).
    Kw_range : (float, float)
        Bounds of the K_w scalings.

    Examples
    --------
    >>> import numpy as np, dobsym
    >>> m = dobsym.DisturbedModel(A=[[0.0]], Bu=[[1.0]], Bw=[[1.0]], Cy=[[1.0]], Cz=[[1.0]])
    >>> sp = dobsym.design_space(m, r=0, Ts=0.01, gamma=1.0,
    ...                          observer={"Q_w": [[1.0]], "R_v": [[1e-2]]})
    >>> sp.names
    ('log_gamma', 'log_q[0]', 'Kw_scale[0]')

    See Also
    --------
    tune : Minimizes an objective over the space.
    tuning_problem : The batch of closed loops the objective is evaluated on.
    dobc : The DOBC design at each point (``Ts=``: sampled-data).
    ESO : The observer gains (``kalman``, ``place``) the space scales.
    """
    check_instance("model", model, DisturbedModel)
    r_ = check_int("r", r, minimum=0)
    T = check_positive("Ts", Ts)
    g = check_positive("gamma", gamma)
    m, q, n = model.m, model.q, model.n
    R_ = np.eye(m) if R is None else as_matrix("R", R, rows=m, cols=m, rows_label=f"m = {m}")
    if not isinstance(tune, tuple) or not tune:
        raise OptionError(f"tune must be a non-empty tuple of {_KINDS}; got {tune!r}")
    for k in tune:
        check_choice("tune", k, _KINDS)
    if model.delay:
        raise ModelError(f"tune: the model has an input delay h = {model.delay:g}; the tuned "
                         "loop is the ESO + DOBC controller without delay compensation")
    eso = ESO(model, r_)
    lo, hi = limits(u_min, u_max, m)
    names: list[str] = []
    lower: list[float] = []
    upper: list[float] = []
    if "gamma" in tune:
        names.append("log_gamma")
        lower.append(-math.log(check_positive("gamma_range", gamma_range)))
        upper.append(-lower[-1])
    L0 = Qw = Rv = Qx = None
    if isinstance(observer, ObserverGain | np.ndarray):
        Ts_g = observer.Ts if isinstance(observer, ObserverGain) else None
        if Ts_g is not None and abs(Ts_g - T) > 1e-12 * T:
            raise ModelError(f"observer: a discrete ESO gain for Ts = {Ts_g:g}, not Ts = {T:g}")
        L0 = as_matrix("observer", np.asarray(observer), rows=eso.l, cols=eso.p)
        kind = "scale"
        form_ = "zoh" if Ts_g is None else check_form(getattr(observer, "form", None))
        obs_names = ["log_L[x]"] + [f"log_L[w{i}]" for i in range(r_ + 1)]
        half = 0.5 * math.log(check_positive("observer_range", observer_range))
    elif isinstance(observer, Mapping):
        bad = set(observer) - {"Q_w", "R_v", "Q_x"}
        if bad or "Q_w" not in observer or "R_v" not in observer:
            raise ModelError(f"observer must have the keys Q_w, R_v (and optionally Q_x); got "
                             f"{sorted(map(str, observer))}")
        Qw = as_matrix("Q_w", observer["Q_w"], rows=q, cols=q, rows_label=f"q = {q}")
        Rv = as_matrix("R_v", observer["R_v"], rows=eso.p, cols=eso.p)
        Qx = None if observer.get("Q_x") is None else as_matrix("Q_x", observer["Q_x"], rows=n,
                                                                  cols=n)
        kind, form_ = "kalman", check_form(form)
        obs_names = [f"log_q[{j}]" for j in range(q)]
        half = math.log(check_positive("observer_range", observer_range))
    else:
        raise ModelError("observer must be a discrete ObserverGain or a mapping with Q_w and "
                         f"R_v; got {type(observer).__name__}")
    if "observer" in tune:
        names += obs_names
        lower += [-half] * len(obs_names)
        upper += [half] * len(obs_names)
    if "Kw" in tune:
        names += [f"Kw_scale[{i}]" for i in range(r_ + 1)]
        lower += [float(Kw_range[0])] * (r_ + 1)
        upper += [float(Kw_range[1])] * (r_ + 1)
    theta0 = np.array([1.0 if nm.startswith("Kw") else 0.0 for nm in names])
    space = DesignSpace(model=model, eso=eso, r=r_, Ts=T, gamma=g, R=R_, form=form_,
                        observer_kind=kind, tune=tuple(k for k in _KINDS if k in tune),
                        names=tuple(names), theta0=theta0, lower=np.array(lower),
                        upper=np.array(upper), u_min=lo, u_max=hi, L0=L0, Q_w=Qw, R_v=Rv,
                        Q_x=Qx)
    space.controller(theta0)  # the start must be a certified design (DesignError if not)
    return space
