"""LMI regions (Chilali & Gahinet 1996) and the LMI design of the high-order ESO, Lemma 3.4.1.

An LMI region is ``D = {z in C : N + z M + conj(z) M^T < 0}`` (N symmetric). The primitives

- :class:`Disk` ``(center, radius)``: ``|z - center| < radius``,
- :class:`HalfPlane` ``(alpha)``: ``Re z < -alpha``,
- :class:`Sector` ``(theta, apex=0)``: ``|Im z| < tan(theta) (apex - Re z)``, the conic
  sector of half-angle ``theta`` about the negative real axis,

combine with ``&`` into an :class:`Intersection` (block-diagonal N, M). An empty intersection
raises :class:`dobsym.DesignError`.

:func:`lmi_observer_gain` solves (3.20a)-(3.20c) with cvxpy and Clarabel.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from .._validation import as_matrix, check_instance, check_positive
from ..errors import ArgumentTypeError, DesignError, ModelError, OptionError
from ..observer import ESO, ObserverGain
from ._search import (
    ATTEMPTS,
    _Attempt,
    _initial_scalings,
    _negative_definite,
    _solve,
    _value,
)

__all__ = [
    "LMIRegion", "Disk", "HalfPlane", "Sector", "Intersection", "ObserverLMI",
    "lmi_observer_gain",
]


# --- regions ------------------------------------------------------------------------------------

class LMIRegion:
    """An LMI region ``{z : N + z M + conj(z) M^T < 0}`` (Chilali & Gahinet 1996).

    Build one from the primitives :class:`Disk`, :class:`HalfPlane`, :class:`Sector` and
    ``&``, or directly as ``LMIRegion.from_matrices(N, M)``.
    """

    @property
    def N(self) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    @property
    def M(self) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    @staticmethod
    def from_matrices(N: ArrayLike, M: ArrayLike) -> LMIRegion:
        """A general region from its characteristic matrices (N symmetric, M square).

        Parameters
        ----------
        N : array_like (d, d)
            The symmetric constant part of the characteristic function (Lemma 3.4.1).
        M : array_like (d, d)
            The coefficient of z.
        """
        return _General(N, M)

    def characteristic(self, z: complex) -> np.ndarray:
        """The Hermitian matrix ``N + z M + conj(z) M^T``.

        Parameters
        ----------
        z : complex
            A point of the complex plane.
        """
        z = complex(z)
        return self.N + z * self.M + np.conj(z) * self.M.T

    def margin(self, z: complex) -> float:
        """``-lambda_max(N + z M + conj(z) M^T)``: positive inside, negative outside.

        Parameters
        ----------
        z : complex
            A point of the complex plane.
        """
        return float(-np.max(np.linalg.eigvalsh(self.characteristic(z))))

    def contains(self, z: ArrayLike) -> bool | np.ndarray:
        """Membership of a point (bool) or of each entry of an array (bool array).

        Parameters
        ----------
        z : complex or array_like of complex
            A point, or points (the result has their shape).
        """
        if np.ndim(z) == 0:
            return self.margin(complex(cast(complex, z))) > 0  # a number or a 0-d array
        arr = np.asarray(z, dtype=complex)
        return np.array([self.margin(v) > 0 for v in arr.ravel()]).reshape(arr.shape)

    def __contains__(self, z: object) -> bool:
        return bool(self.contains(complex(cast(complex, z))))  # TypeError if not a number

    def __and__(self, other: LMIRegion) -> Intersection:
        if not isinstance(other, LMIRegion):
            return NotImplemented
        return Intersection(_parts(self) + _parts(other))

    def real_interval(self) -> tuple[float, float]:
        """``(lo, hi)``: the region meets the real axis in the open interval (lo, hi).

        For these convex regions, symmetric about the real axis, this is also the range of
        ``Re z`` over the region: every eigenvalue placed in it has ``Re z > lo``.
        """
        return _numeric_interval(self.N, self.M)


def _parts(r: LMIRegion) -> tuple[LMIRegion, ...]:
    return r.parts if isinstance(r, Intersection) else (r,)


@dataclass(frozen=True)
class Disk(LMIRegion):
    """Open disk ``|z - center| < radius`` (real center):
    N = [[-radius, -center], [-center, -radius]], M = [[0, 1], [0, 0]]."""

    center: float
    radius: float

    def __post_init__(self) -> None:
        c = complex(self.center)
        if c.imag != 0 or not math.isfinite(c.real):
            raise ModelError(f"Disk center must be real and finite (a region symmetric about "
                             f"the real axis); got {self.center!r}")
        object.__setattr__(self, "center", c.real)
        object.__setattr__(self, "radius", check_positive("Disk radius", self.radius))

    @property
    def N(self) -> np.ndarray:
        return np.array([[-self.radius, -self.center], [-self.center, -self.radius]])

    @property
    def M(self) -> np.ndarray:
        return np.array([[0.0, 1.0], [0.0, 0.0]])

    def real_interval(self) -> tuple[float, float]:
        return (self.center - self.radius, self.center + self.radius)


@dataclass(frozen=True)
class HalfPlane(LMIRegion):
    """Open half-plane ``Re z < -alpha``: N = [2 alpha], M = [1]."""

    alpha: float

    def __post_init__(self) -> None:
        a = float(self.alpha)
        if not math.isfinite(a):
            raise ModelError(f"HalfPlane alpha must be finite; got {self.alpha!r}")
        object.__setattr__(self, "alpha", a)

    @property
    def N(self) -> np.ndarray:
        return np.array([[2.0 * self.alpha]])

    @property
    def M(self) -> np.ndarray:
        return np.array([[1.0]])

    def real_interval(self) -> tuple[float, float]:
        return (-math.inf, -self.alpha)


@dataclass(frozen=True)
class Sector(LMIRegion):
    """Conic sector of half-angle ``theta`` (0 < theta <= pi/2) about the negative real
    axis with apex ``apex``: ``|Im z| < tan(theta) (apex - Re z)``. With s = sin(theta),
    c = cos(theta): M = [[s, c], [-c, s]], N = -apex (M + M^T)."""

    theta: float
    apex: float = 0.0

    def __post_init__(self) -> None:
        t = float(self.theta)
        if not (0 < t <= math.pi / 2):
            raise ModelError(f"Sector theta must satisfy 0 < theta <= pi/2; got {self.theta!r}")
        object.__setattr__(self, "theta", t)
        object.__setattr__(self, "apex", float(self.apex))

    @property
    def M(self) -> np.ndarray:
        s, c = math.sin(self.theta), math.cos(self.theta)
        return np.array([[s, c], [-c, s]])

    @property
    def N(self) -> np.ndarray:
        return -self.apex * (self.M + self.M.T)

    def real_interval(self) -> tuple[float, float]:
        return (-math.inf, self.apex)


@dataclass(frozen=True)
class Intersection(LMIRegion):
    """Intersection of LMI regions: N, M block-diagonal. Empty -> :class:`DesignError`."""

    parts: tuple[LMIRegion, ...]

    def __post_init__(self) -> None:
        lo, hi = self.real_interval()
        if not lo < hi:
            names = " & ".join(repr(p) for p in self.parts)
            raise DesignError(f"the LMI region {names} is empty (its real parts would need "
                              f"{lo:g} < Re z < {hi:g})")

    @property
    def N(self) -> np.ndarray:
        return scipy.linalg.block_diag(*(p.N for p in self.parts))

    @property
    def M(self) -> np.ndarray:
        return scipy.linalg.block_diag(*(p.M for p in self.parts))

    def real_interval(self) -> tuple[float, float]:
        ivs = [p.real_interval() for p in self.parts]
        return (max(a for a, _ in ivs), min(b for _, b in ivs))


@dataclass(frozen=True, eq=False)
class _General(LMIRegion):
    N_: np.ndarray
    M_: np.ndarray

    def __init__(self, N: ArrayLike, M: ArrayLike) -> None:
        N_ = as_matrix("N", N)
        d = N_.shape[0]
        M_ = as_matrix("M", M, rows=d, cols=d)
        if N_.shape != (d, d) or not np.allclose(N_, N_.T, rtol=0, atol=1e-12 * max(
                1.0, float(np.max(np.abs(N_))))):
            raise ModelError(f"N must be a symmetric square matrix; got shape {N_.shape}")
        object.__setattr__(self, "N_", 0.5 * (N_ + N_.T))
        object.__setattr__(self, "M_", M_)
        lo, hi = self.real_interval()
        if not lo < hi:
            raise DesignError("the LMI region is empty: N + x (M + M^T) < 0 has no real x")

    @property
    def N(self) -> np.ndarray:
        return self.N_

    @property
    def M(self) -> np.ndarray:
        return self.M_


def _numeric_interval(N: np.ndarray, M: np.ndarray) -> tuple[float, float]:
    """Real interval of a general LMI region by convexity of lambda_max(N + x (M + M^T))."""
    import scipy.optimize

    S = M + M.T

    def f(x: float) -> float:
        return float(np.max(np.linalg.eigvalsh(N + x * S)))

    res = scipy.optimize.minimize_scalar(f)
    x0 = float(res.x)
    if f(x0) >= 0:
        return (0.0, 0.0)
    ends = []
    for sgn in (-1.0, 1.0):
        step = 1.0
        while f(x0 + sgn * step) < 0 and step < 1e12:
            step *= 2.0
        if step >= 1e12:
            ends.append(sgn * math.inf)
            continue
        a, b = x0, x0 + sgn * step
        for _ in range(100):
            c = 0.5 * (a + b)
            a, b = (c, b) if f(c) < 0 else (a, c)
        ends.append(0.5 * (a + b))
    return (ends[0], ends[1])


# --- Lemma 3.4.1 ------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False, kw_only=True)
class ObserverLMI(ObserverGain):
    """ESO gain from Lemma 3.4.1 (eqs. 3.20a-3.20c) and its certificate.

    An :class:`~dobsym.ObserverGain` (``method="lmi"``, ``requested=None``: the LMIs place
    the eigenvalues in a region, not at poles), accepted wherever a gain L is.

    Attributes
    ----------
    L : ndarray (l, p)
        Observer gain ``L = P^{-1} Y``.
    alpha, delta : float
        The constants of (3.20); ``alpha`` is the certified value
        ``1 / lambda_max(K P^{-1} K^T)``, the largest alpha for which (3.20b) holds at P.
    P : ndarray (l, l)
        The Lyapunov matrix of (3.20) (original coordinates).
    Y : ndarray (l, p)
        ``Y = P L``.
    K : ndarray (k, l)
        The output map of (3.19) bounded in (3.21) (K = [Kx, Kv Phi] for a DOBC, Psi for a
        DOBP, Sec. 5.3).
    region : LMIRegion
    eigenvalues : ndarray
        ``eig(A_bar - L C_bar)``, all inside ``region``.
    requested : None
        No poles are requested (see ``region``).
    method : str
        ``"lmi"``.
    status : str
        The solver's status of the accepted solve. Any status is accepted ("optimal",
        "optimal_inaccurate", ...) when the re-check holds: the re-check, not the status,
        decides (see :func:`lmi_observer_gain`, Notes).
    solver, attempt : str
        Which solver (``"CLARABEL"`` or ``"SCS"``) and which attempt of the fallback chain gave
        the answer: ``"clarabel"`` (default settings, first scaling), ``"clarabel, rescaled"``
        (another candidate scaling), ``"clarabel, tight tolerances"`` or ``"scs"``.
    margins : dict
        Eigenvalue margins of the assembled LMIs in the solver's (scaled) coordinates:
        ``"3.20a"`` = lambda_max (<= 0), ``"3.20b"`` = lambda_min (>= 0), ``"3.20c"`` =
        lambda_max (< 0), ``"P"`` = lambda_min (> 0), ``"region"`` = the smallest region
        margin of the eigenvalues (> 0).
    scaling : ndarray (l,)
        The diagonal similarity ``T`` (eta = T xi) under which the LMIs were solved.
    search : tuple of (delta, alpha)
        Every delta tried (alpha = 0 where infeasible or not solved accurately).
    """

    requested: None = None
    method: str = "lmi"
    alpha: float
    delta: float
    P: np.ndarray
    Y: np.ndarray
    K: np.ndarray
    region: LMIRegion
    status: str
    margins: dict = field(repr=False)
    scaling: np.ndarray = field(repr=False)
    search: tuple = field(repr=False, default=())
    solver: str = "CLARABEL"
    attempt: str = "clarabel"

    @property
    def alpha_delta(self) -> float:
        """The product alpha delta maximized in Remark 3.1."""
        return self.alpha * self.delta

    def bound(self, eps: float) -> float:
        """Ultimate bound (3.21) on ``||K e_eta||`` for ``||w^{(r+1)}|| <= eps``:
        ``eps sqrt(1 / (2 alpha delta))``.

        Parameters
        ----------
        eps : float
            The bound eps_{r+1} >= 0 of Asm. 3.2 on ||w^{(r+1)}(t)||.
        """
        e = check_positive("eps", eps, allow_zero=True)
        return e * math.sqrt(1.0 / (2.0 * self.alpha * self.delta))


@dataclass
class _Solved:
    alpha: float  # certified, original units
    delta: float
    Ps: np.ndarray
    Ys: np.ndarray
    status: str
    margins: dict
    T: np.ndarray
    solver: str = "CLARABEL"
    attempt: str = "clarabel"


class _Problem:
    """(3.20a)-(3.20c) under a diagonal similarity, compiled once (cvxpy DPP parameters).

    With eta = T xi, y_s = y / c, w^{(r+1)} = sqrt(rho) v and K_s = K T / kappa:
    A_s = T^-1 A T, C_s = C T / c, B_s = sqrt(rho) T^-1 B1, and
    P = rho T^-1 P_s T^-1, Y = rho T^-1 Y_s / c, alpha = alpha_s rho / kappa^2, L = T L_s / c
    map solutions one-to-one, with the same delta and the same eigenvalues.
    """

    EPS = 1e-8  # default strictness margin of (3.20a), (3.20c) and P > 0 (scaled units)

    def __init__(self, eso: ESO, K: np.ndarray, region: LMIRegion) -> None:
        import cvxpy as cp

        self.eso, self.K, self.region = eso, K, region
        l, p, q = eso.l, eso.p, eso.q
        self.N, self.M = region.N, region.M
        self.As = cp.Parameter((l, l))
        self.Cs = cp.Parameter((p, l))
        self.Bs = cp.Parameter((l, q))
        self.G = cp.Parameter((l, l), PSD=True)
        self.d = cp.Parameter(nonneg=True)
        self.P = cp.Variable((l, l), symmetric=True)
        self.Y = cp.Variable((l, p))
        self.a = cp.Variable()
        self.e = cp.Parameter(nonneg=True, value=self.EPS)
        PA = self.P @ self.As - self.Y @ self.Cs
        La = self._dissipation(self.P, PA, self.Bs, self.d, cp.bmat)
        Lc = cp.kron(self.N, self.P) + cp.kron(self.M, PA) + cp.kron(self.M.T, PA.T)
        e = self.e
        cons = [0.5 * (La + La.T) << -e * np.eye(La.shape[0]),
                self.P - self.a * self.G >> 0,
                0.5 * (Lc + Lc.T) << -e * np.eye(Lc.shape[0])]
        if self._needs_positive_P():
            cons.append(self.P >> e * np.eye(l))
        self.prob = cp.Problem(cp.Maximize(self.a), cons)

    def _needs_positive_P(self) -> bool:
        # a disk block [[-r P, .], [., -r P]] < 0 already forces P > 0
        return not any(isinstance(r, Disk) for r in _parts(self.region))

    def set_scaling(self, T: np.ndarray) -> None:
        e = self.eso
        T = np.asarray(T, dtype=float)
        self.T = T
        As = e.A * T[None, :] / T[:, None]
        Cs = e.C * T[None, :]
        self.c = float(np.linalg.norm(Cs, 2))
        Cs = Cs / self.c
        B0 = e.Bw / T[:, None]
        self.rho = float(np.linalg.norm(As, 2) / np.linalg.norm(B0, 2) ** 2) or 1.0
        Ks = self.K * T[None, :]
        self.kappa = float(np.linalg.norm(Ks, 2))
        Ks = Ks / self.kappa
        self.Ks = Ks
        self.As.value, self.Cs.value = As, Cs
        self.Bs.value = math.sqrt(self.rho) * B0
        G = Ks.T @ Ks
        self.G.value = 0.5 * (G + G.T)

    def solve(self, delta: float, attempt: _Attempt = ATTEMPTS[0]) -> _Solved | str:
        """A re-checked solution at the current scaling with one solver setting, or the
        reason there is none (the solver's status, or ``"<status>, not verified"`` when the
        answer failed the re-check)."""
        import cvxpy as cp

        self.d.value = delta
        self.e.value = attempt.strictness
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # "solution may be inaccurate"
                self.prob.solve(solver=attempt.solver, **attempt.options)
        except cp.error.SolverError:
            return "solver_error"
        status = str(self.prob.status)
        if self.P.value is None or self.Y.value is None or status.startswith("infeasible"):
            return status
        out = self._verify(delta, status)
        if isinstance(out, str):
            return f"{status}, {out.replace('_', ' ')}"
        out.solver, out.attempt = attempt.solver, attempt.label
        return out

    def _dissipation(self, P: Any, PA: Any, B: Any, delta: Any,
                     bmat: Callable[[list], Any]) -> Any:
        """(3.20a) in scaled coordinates (<= 0): with ``bmat = cvxpy.bmat`` the constraint,
        with ``numpy.block`` its value at a solution."""
        q = B.shape[1]
        return bmat([[PA + PA.T + 2 * delta * P, P @ B], [B.T @ P, -np.eye(q)]])

    def _error_matrix(self, L: np.ndarray) -> np.ndarray:
        """The error matrix whose eigenvalues must lie in the region: A_bar - L C_bar."""
        return self.eso.A - L @ self.eso.C

    def _region_slack(self, Ps: np.ndarray) -> float:
        """How far (3.20c) may exceed 0 at a verified solution (0: strictly negative)."""
        return 0.0

    def _verify(self, delta: float, status: str) -> _Solved | str:
        P = _value(self.P)
        Ps = 0.5 * (P + P.T)
        Ys = np.asarray(self.Y.value)
        As, Cs, Bs = _value(self.As), _value(self.Cs), _value(self.Bs)
        try:
            ch = np.linalg.cholesky(Ps)
        except np.linalg.LinAlgError:
            return "not_positive_definite"
        PA = Ps @ As - Ys @ Cs
        La = self._dissipation(Ps, PA, Bs, delta, np.block)
        Lc = np.kron(self.N, Ps) + np.kron(self.M, PA) + np.kron(self.M.T, PA.T)
        # certified alpha: P - a Ks^T Ks >= 0  <=>  a <= 1 / lambda_max(Ks P^-1 Ks^T)
        W = scipy.linalg.solve_triangular(ch, self.Ks.T, lower=True)
        a_s = 1.0 / float(np.max(np.linalg.eigvalsh(W.T @ W)))
        Ls = np.linalg.solve(Ps, Ys)
        eig = np.linalg.eigvals(self._error_matrix(self.T[:, None] * Ls / self.c))
        margins = {
            "3.20a": float(np.max(np.linalg.eigvalsh(0.5 * (La + La.T)))),
            "3.20b": float(np.min(np.linalg.eigvalsh(Ps - a_s * _value(self.G)))),
            "3.20c": float(np.max(np.linalg.eigvalsh(0.5 * (Lc + Lc.T)))),
            "P": float(np.min(np.linalg.eigvalsh(Ps))),
            "region": float(min(self.region.margin(z) for z in eig)),
        }
        # accepted only with a margin above the re-check's own round-off (RECHECK_FACTOR)
        slack = self._region_slack(Ps)
        lc_ok = _negative_definite(Lc) if slack == 0 else margins["3.20c"] < slack
        if not _negative_definite(La) or not lc_ok or margins["region"] <= 0:
            return "not_verified"
        return _Solved(a_s * self.rho / self.kappa**2, delta, Ps, Ys, status, margins,
                       self.T.copy())

    def refine(self, sol: _Solved, passes: int = 2) -> _Solved:
        """Equilibrate P (T <- T diag(P_s)^-1/2) and re-solve at the same delta."""
        best = sol
        for _ in range(passes):
            T = best.T / np.sqrt(np.diag(best.Ps))
            self.set_scaling(T / math.exp(float(np.mean(np.log(T)))))
            new = self.solve(best.delta)
            if isinstance(new, str):
                break
            if new.alpha >= best.alpha * (1 - 1e-9):
                best = new
        return best

    def result(self, sol: _Solved, search: tuple) -> ObserverLMI:
        T, rho = sol.T, self.rho_of(sol.T)
        c = float(np.linalg.norm(self.eso.C * T[None, :], 2))
        Tinv = 1.0 / T
        P = rho * (Tinv[:, None] * sol.Ps * Tinv[None, :])
        Y = rho * (Tinv[:, None] * sol.Ys) / c
        L = T[:, None] * np.linalg.solve(sol.Ps, sol.Ys) / c
        eig = np.linalg.eigvals(self.eso.A - L @ self.eso.C)
        for arr in (L, P, Y, T, eig):
            arr.flags.writeable = False
        return ObserverLMI(L=L, eigenvalues=eig, requested=None, method="lmi", alpha=sol.alpha,
                           delta=sol.delta, P=0.5 * (P + P.T), Y=Y, K=self.K,
                           region=self.region, status=sol.status, margins=sol.margins,
                           scaling=T, search=search, solver=sol.solver, attempt=sol.attempt)

    def rho_of(self, T: np.ndarray) -> float:
        As = self.eso.A * T[None, :] / T[:, None]
        B0 = self.eso.Bw / T[:, None]
        return float(np.linalg.norm(As, 2) / np.linalg.norm(B0, 2) ** 2) or 1.0


def lmi_observer_gain(
    eso: ESO, K: ArrayLike, region: LMIRegion, *, delta: float | None = None,
    Ts: float | None = None, form: str = "current",
) -> ObserverLMI:
    """ESO gain L of Lemma 3.4.1: maximize alpha subject to (3.20a)-(3.20c), L = P^{-1} Y.

    Then ``||K e_eta(t)||`` of (3.19) converges exponentially to the ball (3.21)
    ``eps_{r+1} sqrt(1 / (2 alpha delta))`` and ``eig(A_bar - L C_bar)`` lies in ``region``.

    Parameters
    ----------
    eso : ESO
    K : array_like (k, l)
        Output of the error system to bound: ``[Kx, Kv Phi]`` for the DOBC (Sec. 3.4),
        ``Psi(Dt)`` for the DOBP (Sec. 5.3, where (3.20b) becomes P - alpha Psi^T Psi >= 0),
        or the identity.
    region : LMIRegion
        Where the observer eigenvalues must lie (:class:`Disk`, :class:`HalfPlane`,
        :class:`Sector` and their ``&``).
    Ts, form : optional
        With ``Ts``: the sampled ESO of that period and ``form`` (``"current"`` or
        ``"predictor"``), by the discrete Lemma 3.4.1 of :mod:`dobsym._lmi_discrete` (delta-
        operator LMIs, the same ball (3.21); ``region`` is then a region of the z-plane inside
        the unit disk); the result carries ``Ts`` and ``form``.
    delta : float, optional
        The decay rate of (3.20a). Given: one LMI solve maximizing alpha. None: a bracketed
        1-D search over delta in (0, -lo), lo the leftmost real point of the region (which
        must therefore be bounded on the left), maximizing alpha delta (Remark 3.1): a
        geometric grid of 6 points, then a bounded Brent search on log(delta) between the
        neighbours of the best one (to 3 % in delta).

    Notes
    -----
    Scaling. The data of these LMIs span many decades (MAGLEV: 1e-3 to 1e5; glucose:
    alpha delta ~ 1e-18), and the solver's tolerances are absolute. The problem is solved
    in coordinates ``eta = T xi`` with T diagonal, which maps (3.20a)-(3.20c) into the same
    LMIs for (T^-1 A_bar T, C_bar T, T^-1 B_bar_1, K T) with P_s = T P T, Y_s = T Y and
    leaves alpha, delta and the eigenvalues unchanged; in addition C_bar and K are
    normalized to unit norm and B_bar_1 is scaled so that ||B_s||^2 = ||A_s|| (rescalings of
    y, of alpha and of P). T starts from the diagonal of the Lyapunov matrix of a reference
    observer (all poles at the middle of the region), and is then refined by equilibrating
    the solver's P_s (T <- T diag(P_s)^-1/2) and solving again.

    Re-check, not status. Every answer, whatever the solver's status ("optimal",
    "optimal_inaccurate", ...), is re-checked on the eigenvalues of the assembled LMIs
    (3.20a) and (3.20c) and of P, and alpha is certified as 1 / lambda_max(K P^-1 K^T). The
    stated margin: each LMI block, congruence-scaled to a unit diagonal, must be negative
    definite by more than 16 dim eps times its norm (the eigensolver's own round-off,
    ``RECHECK_FACTOR``), P must have a Cholesky factor and the eigenvalues of
    A_bar - L C_bar must lie inside the region. An answer that fails is refused whatever its
    status, and the next attempt is taken: the problem under another candidate scaling,
    Clarabel with tighter tolerances, then SCS (``ATTEMPTS``); an infeasibility certificate
    ends the chain. The result records the accepted ``status``, ``solver`` and ``attempt``.

    Returns
    -------
    ObserverLMI
        An :class:`~dobsym.ObserverGain` (``method="lmi"``) with the certificate of (3.20).

    Raises
    ------
    ModelError
        K of the wrong width, or zero K.
    OptionError
        delta not finite and > 0.
    ArgumentTypeError
        ``eso`` not an ESO, ``region`` not an LMIRegion.
    DesignError
        (3.20) infeasible (for the given delta, or for every delta tried), a delta search
        on a region unbounded on the left, or a region in the closed right half-plane (no
        decay rate delta > 0 exists there).
    SolverError
        No attempt of the chain gave an answer that passes the re-check; ``status`` carries
        the last reason and the message every attempt's.

    Examples
    --------
    >>> import numpy as np
    >>> import dobsym
    >>> from dobsym import Disk
    >>> case = dobsym.examples.delayed_oscillator()
    >>> eso = dobsym.ESO(case.model, 3)
    >>> res = dobsym.lmi_observer_gain(eso, np.eye(eso.l), Disk(0, 40), delta=5.0)  # K = I
    >>> bool(all(z in Disk(0, 40) for z in res.eigenvalues))
    True

    See Also
    --------
    ESO : The high-order ESO and its other gain designs (placement, Kalman).
    Disk : A disk region; also HalfPlane, Sector and their intersection.
    dobp_observer_gain : The same design for the DOBP (Sec. 5.3).
    controller : Combines the gain with a DOBC law.
    """
    if Ts is not None:  # the discrete-time Lemma 3.4.1 (z-plane region)
        from ._discrete import lmi_observer_gain_sampled

        return lmi_observer_gain_sampled(eso, K, region, Ts=Ts, form=form, delta=delta)
    check_instance("eso", eso, ESO)
    if not isinstance(region, LMIRegion):
        raise ArgumentTypeError(f"region must be an LMIRegion (Disk, HalfPlane, Sector, ...); "
                                f"got {type(region).__name__}")
    K_ = as_matrix("K", K, cols=eso.l, cols_label=f"l = {eso.l}", vector="row")
    if not np.any(K_):
        raise ModelError("K must be nonzero (with K = 0, alpha in (3.20b) is unbounded)")
    lo, hi = region.real_interval()
    d0 = None if delta is None else check_positive("delta", delta, error=OptionError)
    if lo >= 0:
        raise DesignError(f"the region {region!r} lies in the right half-plane (every "
                          f"eigenvalue in it has Re z > {lo:g} >= 0): no decay rate delta > 0 "
                          "of (3.20a) exists there; choose a region in the left half-plane")
    if d0 is not None:
        if math.isfinite(lo) and d0 >= -lo:
            raise DesignError(f"delta = {d0:g} is not achievable in this region: every "
                              f"eigenvalue has Re z > {lo:g}, so delta < {-lo:g}")
    elif not math.isfinite(lo):
        raise DesignError("the delta search needs a region bounded on the left (intersect "
                          "it with a Disk or give delta)")
    if hi <= lo:  # pragma: no cover - regions refuse to be empty
        raise DesignError("the LMI region is empty")
    mid = 0.5 * (lo + min(hi, 0.0)) if math.isfinite(lo) else (2 * hi if hi < 0 else -1.0)
    omega0 = max(-mid, 1e-12)
    prob = _Problem(eso, K_, region)
    # lo is finite when delta is searched (checked above)
    sol, search = _solve(prob, _initial_scalings(eso, K_, omega0), d0, float(-lo))
    return prob.result(sol, search)
