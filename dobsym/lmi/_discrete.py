"""Lemma 3.4.1 in discrete time: the LMI design of a sampled ESO gain.

The error of the discrete ESO (:mod:`dobsym._discrete_eso`) obeys ``e_{k+1} = F e_k + Ts G
omega_k`` with ``F = Phi_a - L C`` (predictor form) or ``F = Phi_a - L (C Phi_a)`` (current form:
``(I - L C) Phi_a``), ``Ts G = int_0^Ts e^{A_bar s} ds Bw_bar`` and ``omega_k`` the held value of
w^{(r+1)} over the period. In the delta-operator form ``F = I + Ts A_d`` (``A_d -> A_bar - L
C_bar`` and ``G -> Bw_bar`` as Ts -> 0), with ``V = e' P e``, ``Y = P L`` and ``H = P A_d =
(P F - P) / Ts`` (linear in P, Y):

    [[H + H' + 2 delta P, P G, sqrt(Ts) H'],
     [G' P, -I, sqrt(Ts) G' P],
     [sqrt(Ts) H, sqrt(Ts) P G, -P]] <= 0                       (discrete (3.20a))
    P - alpha K' K >= 0                                        (3.20b)
    N (x) P + M (x) (P F) + M' (x) (P F)' < 0                   (3.20c)

The first is ``V_{k+1} <= (1 - 2 delta Ts) V_k + Ts ||omega_k||^2`` (its Schur complement), so
``||K e_k||`` converges exponentially to the same ball as (3.21),

    ||K e|| <= eps sqrt(1 / (2 alpha delta)),

for ``||omega_k|| <= eps``, every eigenvalue of F has ``|z|^2 <= 1 - 2 delta Ts``, and as
Ts -> 0 the LMIs become (3.20a)-(3.20c) themselves (the delta-operator form keeps them well
conditioned at fast sampling, where F'PF - P would cancel). The third puts eig(F) in the LMI
region, a region of the z-plane inside the unit disk (a :class:`~dobsym.Disk` |z - c| < rho with
|c| + rho <= 1, or an intersection with one). ``alpha delta`` is maximized over delta as in
Remark 3.1, with the scaled, re-checked machinery of :func:`dobsym.lmi_observer_gain`.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._linalg import zoh
from .._validation import as_matrix, check_choice, check_instance, check_positive
from ..errors import ArgumentTypeError, DesignError, ModelError, OptionError
from ..observer import ESO, FORMS, augmented_zoh
from ._continuous import Disk, LMIRegion, ObserverLMI, _parts, _Problem, _Solved
from ._search import _solve

__all__ = ["lmi_observer_gain_sampled"]


class _DiscreteProblem(_Problem):
    """The LMIs of the module docstring under a diagonal similarity (as :class:`_Problem`)."""

    def __init__(self, eso: ESO, K: np.ndarray, region: LMIRegion, Ts: float,
                 form: str) -> None:
        self.form, self.Ts = form, Ts
        Phi_a, _ = augmented_zoh(eso, Ts)
        self.Ad = Phi_a
        self.Cd = eso.C if form == "predictor" else eso.C @ Phi_a
        self.Gw = zoh(eso.A, eso.Bw, Ts, what="the sampled disturbance input")[1] / Ts
        super().__init__(eso, K, region)

    def _needs_positive_P(self) -> bool:
        return True

    def set_scaling(self, T: np.ndarray) -> None:
        T = np.asarray(T, dtype=float)
        self.T = T
        As = self.Ad * T[None, :] / T[:, None]
        Cs = self.Cd * T[None, :]
        self.c = float(np.linalg.norm(Cs, 2))
        B0 = self.Gw / T[:, None]
        self.rho = self._rho(As, B0)
        Ks = self.K * T[None, :]
        self.kappa = float(np.linalg.norm(Ks, 2))
        self.Ks = Ks / self.kappa
        self.As.value, self.Cs.value = As, Cs / self.c
        self.Bs.value = math.sqrt(self.rho) * B0
        G = self.Ks.T @ self.Ks
        self.G.value = 0.5 * (G + G.T)

    def _rho(self, As: np.ndarray, B0: np.ndarray) -> float:
        """||A_d|| / ||G||^2 in scaled coordinates (as the continuous ||A_s|| / ||B_s||^2)."""
        Ad = (As - np.eye(As.shape[0])) / self.Ts
        return float(np.linalg.norm(Ad, 2) / np.linalg.norm(B0, 2) ** 2) or 1.0

    def rho_of(self, T: np.ndarray) -> float:
        return self._rho(self.Ad * T[None, :] / T[:, None], self.Gw / T[:, None])

    def _error_matrix(self, L: np.ndarray) -> np.ndarray:
        return self.Ad - L @ self.Cd

    def _dissipation(self, P: Any, PF: Any, B: Any, delta: Any,
                     bmat: Callable[[list], Any]) -> Any:
        """The discrete (3.20a) of the module docstring (<= 0), as :meth:`_Problem._dissipation`."""
        q = B.shape[1]
        H = (PF - P) / self.Ts
        h = math.sqrt(self.Ts)
        return bmat([[H + H.T + 2 * delta * P, P @ B, h * H.T],
                     [B.T @ P, -np.eye(q), h * B.T @ P],
                     [h * H, h * P @ B, -P]])

    def _region_slack(self, Ps: np.ndarray) -> float:
        # (3.20a) must hold strictly as assembled: it is the bound. (3.20c) only implies the
        # region, which is checked on the eigenvalues themselves; at fast sampling the disk
        # LMI sits near its boundary (F ~ I), so a rounding-level violation relative to ||P||
        # is accepted there when the eigenvalues are verified inside.
        return 1e-9 * float(np.max(np.linalg.eigvalsh(Ps)))

    def result_sampled(self, sol: _Solved, search: tuple, Ts: float) -> ObserverLMI:
        T, rho = sol.T, self.rho_of(sol.T)
        c = float(np.linalg.norm(self.Cd * T[None, :], 2))
        Tinv = 1.0 / T
        P = rho * (Tinv[:, None] * sol.Ps * Tinv[None, :])
        Y = rho * (Tinv[:, None] * sol.Ys) / c
        L = T[:, None] * np.linalg.solve(sol.Ps, sol.Ys) / c
        eig = np.linalg.eigvals(self._error_matrix(L))
        for arr in (L, P, Y, T, eig):
            arr.flags.writeable = False
        return ObserverLMI(
            L=L, eigenvalues=eig, requested=None, method="lmi", alpha=sol.alpha,
            delta=sol.delta, P=0.5 * (P + P.T), Y=Y, K=self.K, region=self.region,
            status=sol.status, margins=sol.margins, scaling=T, search=search, Ts=Ts,
            form=self.form, solver=sol.solver, attempt=sol.attempt)


def _check_region(region: object) -> LMIRegion:
    if not isinstance(region, LMIRegion):
        raise ArgumentTypeError(f"region must be an LMIRegion (Disk, HalfPlane, Sector, ...); "
                                f"got {type(region).__name__}")
    disks = [r for r in _parts(region) if isinstance(r, Disk)]
    if not any(abs(d.center) + d.radius <= 1.0 for d in disks):
        raise DesignError(f"the region {region!r} of a sampled ESO must lie inside the unit "
                          "disk (it is a region of the z-plane): give a Disk(center, radius) "
                          "with |center| + radius <= 1, or intersect with one")
    return region


def _inner_radius(region: LMIRegion) -> float:
    """A lower bound of |z| over the region (from its disks): |z|^2 <= 1 - 2 delta Ts bounds
    delta."""
    return max([max(abs(d.center) - d.radius, 0.0) for d in _parts(region)
                if isinstance(d, Disk)], default=0.0)


def _scalings(eso: ESO, K: np.ndarray, region: LMIRegion, Ts: float,
              Phi_a: np.ndarray) -> list[np.ndarray]:
    """Candidate diagonal similarities (as for the continuous LMI): equilibrate the discrete
    Lyapunov matrix of a reference observer — the continuous all-poles-at-one-value ESO whose
    sampled poles sit near the region's centre, discretized — weighted by K' K; then balancing
    of Phi_a; then none."""
    out = []
    disks = [d for d in _parts(region) if isinstance(d, Disk) and d.center > 0]
    z0 = disks[0].center if disks else 0.5
    try:
        L0 = eso._bandwidth_gain(-math.log(min(max(z0, 1e-6), 0.999)) / Ts)[0]
        F0 = eso.discretize(L0, Ts).Phi
        G = K.T @ K / np.linalg.norm(K, 2) ** 2 + 1e-6 * np.eye(eso.l)
        with warnings.catch_warnings():  # a heuristic scaling: an ill-conditioned solve is
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)  # only a worse guess
            P0 = scipy.linalg.solve_discrete_lyapunov(F0.T, G)
        d = np.diag(P0)
        if np.all(np.isfinite(d)) and np.all(d > 0):
            out.append(1.0 / np.sqrt(d))
    except (DesignError, ValueError, np.linalg.LinAlgError):
        pass
    _, (s, _) = scipy.linalg.matrix_balance(Phi_a, permute=False, separate=True)
    out += [np.asarray(s, dtype=float), np.ones(Phi_a.shape[0])]
    return [t / math.exp(float(np.mean(np.log(t)))) for t in out]


def lmi_observer_gain_sampled(eso: ESO, K: ArrayLike, region: LMIRegion, *, Ts: float,
                              form: str = "current",
                              delta: float | None = None) -> ObserverLMI:
    """Sampled ESO gain of the discrete Lemma 3.4.1 (see the module docstring).

    ``delta`` in (0, 1 / (2 Ts)) is the decay rate of V per time unit (given: one solve
    maximizing alpha; None: a search maximizing alpha delta). Raises like
    :func:`dobsym.lmi_observer_gain`;
    DesignError for a region not inside the unit disk.
    """
    check_instance("eso", eso, ESO)
    reg = _check_region(region)
    K_ = as_matrix("K", K, cols=eso.l, cols_label=f"l = {eso.l}", vector="row")
    if not np.any(K_):
        raise ModelError("K must be nonzero (with K = 0, alpha in (3.20b) is unbounded)")
    T = check_positive("Ts", Ts)
    check_choice("form", form, FORMS)
    if delta is not None:
        d0 = check_positive("delta", delta, error=OptionError)
        if d0 >= 0.5 / T:
            raise OptionError(f"delta must be in (0, 1 / (2 Ts)) = (0, {0.5 / T:g}) for a "
                              f"sampled ESO (V decays by 1 - 2 delta Ts per sample); got "
                              f"{delta!r}")
    prob = _DiscreteProblem(eso, K_, reg, T, form)
    dmax = (1.0 - _inner_radius(reg) ** 2) / (2.0 * T)
    sol, search = _solve(prob, _scalings(eso, K_, reg, T, prob.Ad),
                         None if delta is None else float(delta), dmax)
    return prob.result_sampled(sol, search, T)
