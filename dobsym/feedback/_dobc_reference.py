"""Reference tracking in the optimal DOBC: the gains K_r,i of a known reference (Sec. 2.3).

With the tracked output ``z = Cz x - Sr rho`` in the cost (2.9), for a reference ``rho(t)``
known to the controller (the preview setting of Sec. 2.4: a known exogenous signal), the
costate offset of (3.4b) gains a term: with ``lambda = S x + v``,

    -v' = Acl^T v + S Bw w - Cz^T Sr rho,   v(t) = int_t^inf e^{Acl^T (s - t)}
                                                    (S Bw w(s) - Cz^T Sr rho(s)) ds,

so the reference enters exactly like a disturbance that enters the cost but not the dynamics
(Bw -> 0 in the dynamics, S Bw -> -Cz^T Sr in the kernel). The recursive integration by parts
of Thm 3.3.1 then gives, beside (3.10),

    u = Kx x + sum_i Kw[i] w^(i) + sum_i Kr[i] rho^(i),
    Kr[i] = Kv (-Acl^T)^{-(i+1)} (-Cz^T Sr)              (continuous, cf. 3.12)

exact (the series terminates) when rho is a polynomial of degree <= r. The sampled-data
design (:mod:`dobsym._dobc_sampled`) discretizes [x; rho_r] exactly (rho_r = [rho; ...;
rho^(r)], the same chain exosystem as w_r, with no entry into x): the x-part (DARE, Kx, Rb) is
unchanged and, the exosystem being block diagonal in (w_r, rho_r), the Stein equation splits;
``X_r - Acl_d' X_r Ar_d = Q_xr + Kx' N_r'`` and ``Kr = -Rb^{-1} (N_r' + Bd' X_r Ar_d)``.

Steady state (constant rho and w; the ideal law, or an ESO whose estimates converge: an ESO of
the design model estimates a constant w without error, so the steady state is the same).
Along the closed loop lambda = S x + v obeys the costate equation ``lambda' = -(A^T lambda +
Cz^T z)`` identically, so at the closed-loop equilibrium

    A x + Bu u + Bw w = 0,   A^T lambda + Cz^T z = 0,   gamma R u + Bu^T lambda = 0:

the KKT conditions of the static problem ``min |Cz x - Sr rho|^2 + gamma u'Ru`` over the
equilibria of (2.8). The steady state is its minimizer (z unique), with no error only when that
minimizer has z = 0. A sufficient condition: ``Cz N`` has full row rank n_z (N a basis of
ker A, so n_z <= dim ker A: the tracked outputs are integrated by the plant, type 1) and the
constant w admits an equilibrium (Bw w in range [A, Bu]); then every equilibrium input can be
completed by a state with z = 0, so z_ss = 0 for every constant rho, and u_ss is the R-smallest
equilibrium input. Without integral action in the plant this fails: if A is invertible,
z_ss = 0 with gamma > 0 forces lambda = 0 and u_ss = 0, an offset (of order gamma) unless
``Sr rho = -Cz A^{-1} Bw w``; invertibility of the static map ([[A, Bu], [Cz, 0]] square and
invertible, Cz full row rank <= m) is not enough for the optimal law, which trades the error
against gamma u'Ru at the equilibrium. The same holds for the sampled-data design (the held
input is constant at the equilibrium, and the per-period cost is Ts times the stage cost).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from .._linalg import cost_exponential
from .._validation import as_matrix
from ..errors import ModelError
from ..model import DisturbedModel
from ._dobc_sampled import SampledGains, _stein_blocks

__all__ = ["check_reference", "continuous_reference_gains", "sampled_reference_gains"]


def check_reference(model: DisturbedModel, reference: object, *,
                    name: str = "reference") -> np.ndarray | None:
    """The selection matrix Sr (n_z, n_rho) of ``z = Cz x - Sr rho`` from ``reference``:
    None/False (no tracking), True (Sr = I: all of z tracks rho) or a matrix with n_z rows;
    ModelError naming the argument (``name``) otherwise."""
    nz = model.Cz.shape[0]
    if reference is None or reference is False:
        return None
    if reference is True:
        return np.eye(nz)
    if isinstance(reference, str | bytes) or np.ndim(reference) == 0:  # type: ignore[arg-type]
        raise ModelError(f"{name} must be True or a selection matrix with n_z = {nz} rows "
                         f"(z = Cz x - Sr rho); got {reference!r:.60}")
    Sr = as_matrix(name, reference, rows=nz, rows_label=f"n_z = {nz}, the rows of Cz")
    if Sr.shape[1] < 1:
        raise ModelError(f"{name} must have at least one column; got shape {Sr.shape}")
    return Sr


def continuous_reference_gains(lu: tuple, Cz: np.ndarray, Sr: np.ndarray, Kv: np.ndarray,
                               r: int) -> tuple[np.ndarray, ...]:
    """Kr[i] = Kv (-Acl^T)^{-(i+1)} (-Cz^T Sr), i = 0..r, from the LU factors of -Acl^T
    (repeated solves, no inverse): the reference analogue of (3.12)."""
    X = -Cz.T @ Sr
    out = []
    for _ in range(r + 1):
        X = scipy.linalg.lu_solve(lu, X)
        out.append(Kv @ X)
    return tuple(out)


def _discretized_reference(model: DisturbedModel, gR: np.ndarray, Sr: np.ndarray, r: int,
                           Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(E, W): e^{H Ts} and the exact per-period cost of [x; rho_r; u] (Van Loan), rho_r the
    chain exosystem with no entry into x and z = Cz x - Sr rho."""
    n, m, nr = model.n, model.m, Sr.shape[1]
    nxi = n + (r + 1) * nr
    H = np.zeros((nxi + m, nxi + m))
    H[:n, :n] = model.A
    H[n : n + r * nr, n + nr : nxi] = np.eye(r * nr)
    H[:n, nxi:] = model.Bu
    Cbar = np.zeros((model.Cz.shape[0], nxi + m))
    Cbar[:, :n] = model.Cz
    Cbar[:, n : n + nr] = -Sr
    Qbar = Cbar.T @ Cbar
    Qbar[nxi:, nxi:] += gR
    return cost_exponential(H * Ts, Qbar * Ts)


def sampled_reference_gains(model: DisturbedModel, gR: np.ndarray, Sr: np.ndarray, r: int,
                            Ts: float, sg: SampledGains) -> tuple[np.ndarray, ...]:
    """Kr[i] (m, n_rho) of the sampled-data design on rho^(i)(t_k) (module docstring), from the
    x-part of the sampled design ``sg`` (S, Kx, Acl, Rb)."""
    n, nr = model.n, Sr.shape[1]
    nxi = n + (r + 1) * nr
    E, W = _discretized_reference(model, gR, Sr, r, Ts)
    Bd, Ard = E[:n, nxi:], E[n:nxi, n:nxi]
    Qxr, Nr = W[:n, n:nxi], W[n:nxi, nxi:]
    C0 = Qxr + sg.Kx.T @ Nr.T  # Ad' S Adr = 0: rho does not enter the dynamics
    X = _stein_blocks(sg.Acl, C0, nr, r, Ts)
    Kr = -np.linalg.solve(sg.Rb, Nr.T + Bd.T @ X @ Ard)
    return tuple(np.array(Kr[:, i * nr : (i + 1) * nr]) for i in range(r + 1))
