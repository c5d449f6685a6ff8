"""LMI regions and the ESO gain of Lemma 3.4.1 (3.20a)-(3.20c), (3.21)."""

from __future__ import annotations

import math

import _roundoff
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import dobsym
from dobsym import ESO, DesignError, DisturbedModel, SolverError, lmi_observer_gain
from dobsym.errors import ArgumentTypeError, OptionError
from dobsym.lmi import Disk, HalfPlane, Intersection, LMIRegion, ObserverLMI, Sector

# floats compared across code paths, SDP solves or study numbers: also run under the
# round-off harness (pytest -m numerics --roundoff SEED, tests/_roundoff.py)
pytestmark = pytest.mark.numerics

ATTEMPT_LABELS = ("clarabel", "clarabel, rescaled", "clarabel, tight tolerances", "scs")

# thesis Sec. 3.6.1: the glucose ESO gain from Lemma 3.4.1, disk of radius 0.5 at the origin
L_GLUCOSE_THESIS = np.array([2.55e-9, -4.34e-9, 1.34e-9, 0.935, 0.497, 0.157, 0.0255])
# thesis Sec. 5.4: delayed oscillator, r = 3, disk of radius 40, delta alpha = 6.87e5
ALPHA_DELTA_OSCILLATOR_THESIS = 6.87e5


def _certify(eso: ESO, res: ObserverLMI) -> None:
    """Re-check (3.20a)-(3.20c) from the returned P, Y, alpha, delta by eigenvalues.

    The matrices are assembled in the original coordinates and then congruence-scaled by
    D = diag(P)^(-1/2) (inertia is invariant under congruence), so the eigenvalue test is
    not swamped by the spread of P's entries. This is independent of the solver's scaling.
    """
    P, Y, a, d = res.P, res.Y, res.alpha, res.delta
    l, q = eso.l, eso.q
    # the solver's status does not decide (it moves with round-off: "optimal" on one CPU,
    # "optimal_inaccurate" on another); this independent re-check does
    assert res.attempt in ATTEMPT_LABELS and res.solver in ("CLARABEL", "SCS")
    assert a > 0 and d > 0
    np.testing.assert_allclose(P, P.T, rtol=0, atol=1e-12 * np.max(np.abs(P)))
    np.testing.assert_allclose(np.linalg.solve(P, Y), res.L, rtol=1e-6,
                               atol=1e-9 * np.max(np.abs(res.L)))
    D = 1.0 / np.sqrt(np.diag(P))
    np.linalg.cholesky(D[:, None] * P * D[None, :])  # P > 0
    PA = P @ eso.A - Y @ eso.C
    La = np.block([[PA + PA.T + 2 * d * P, P @ eso.Bw], [eso.Bw.T @ P, -np.eye(q)]])
    Da = np.concatenate([D, np.ones(q)])
    La = Da[:, None] * La * Da[None, :]
    assert np.max(np.linalg.eigvalsh(La)) <= 1e-9 * np.linalg.norm(La, 2)  # (3.20a)
    Lb = D[:, None] * (P - a * res.K.T @ res.K) * D[None, :]
    assert np.min(np.linalg.eigvalsh(Lb)) >= -1e-9 * np.linalg.norm(Lb, 2)  # (3.20b)
    N, M = res.region.N, res.region.M
    Lc = np.kron(N, P) + np.kron(M, PA) + np.kron(M.T, PA.T)
    Dc = np.tile(D, N.shape[0])
    Lc = Dc[:, None] * Lc * Dc[None, :]
    assert np.max(np.linalg.eigvalsh(0.5 * (Lc + Lc.T))) < 0  # (3.20c)
    eig = np.linalg.eigvals(eso.A - res.L @ eso.C)
    assert all(z in res.region for z in eig)
    assert np.all(eig.real < -d)  # (3.20a) implies a decay rate delta
    assert len(res.eigenvalues) == l


def _psi(model: DisturbedModel, r: int, dt: float) -> np.ndarray:
    """Psi(Dt) = [e^{A Dt}, Gamma_w0, ..., Gamma_wr] by the series of the thesis' Annex 2."""
    A, B1 = model.A, model.Bw
    Phi = scipy.linalg.expm(A * dt)
    blocks = [Phi]
    for i in range(r + 1):
        acc = np.zeros_like(A)
        Aj = np.eye(A.shape[0])
        for j in range(60):
            acc = acc + dt ** (i + 1 + j) / math.factorial(i + 1 + j) * Aj
            Aj = Aj @ A
        blocks.append(acc @ B1)
    return np.hstack(blocks)


# --- regions -----------------------------------------------------------------------------------

def test_disk_membership_and_matrices():
    D = Disk(-3.0, 2.0)
    assert -3 + 1.9j in D and -1.5 in D
    assert -0.9 not in D and -3 + 2.1j not in D
    np.testing.assert_array_equal(D.N, [[-2, 3], [3, -2]])
    np.testing.assert_array_equal(D.M, [[0, 1], [0, 0]])
    np.testing.assert_array_equal(D.contains(np.array([-3, 0, -4 + 1j])), [True, False, True])
    assert D.real_interval() == (-5.0, -1.0)


def test_halfplane_membership():
    H = HalfPlane(2.0)
    assert -2.5 + 100j in H
    assert -1.5 not in H and -2.0 not in H  # open region
    assert H.margin(-3.0) == pytest.approx(2.0)  # 2 alpha + z + conj z = 4 - 6


def test_sector_membership():
    S = Sector(math.pi / 4)
    assert -2 + 1.9j in S
    assert -1 + 2j not in S and 1.0 not in S
    S2 = Sector(math.pi / 6, apex=-1.0)
    assert -3 + 1j in S2  # tan(30 deg) * 2 = 1.15 > 1
    assert -2 + 1j not in S2  # tan(30 deg) * 1 = 0.58 < 1


def test_intersection_membership_and_blocks():
    R = Disk(0, 5) & HalfPlane(1) & Sector(math.pi / 3)
    assert isinstance(R, Intersection) and len(R.parts) == 3
    assert -2 + 1j in R
    assert -0.5 not in R  # outside the half-plane
    assert -6.0 not in R  # outside the disk
    assert -1.5 + 4j not in R  # outside the sector
    assert R.N.shape == (5, 5) and R.M.shape == (5, 5)
    assert R.real_interval() == (-5.0, -1.0)


def test_empty_region_raises():
    with pytest.raises(DesignError, match="is empty"):
        Disk(0, 5) & HalfPlane(10)
    with pytest.raises(DesignError, match="is empty"):
        LMIRegion.from_matrices(scipy.linalg.block_diag(Disk(0, 5).N, [[20.0]]),
                                scipy.linalg.block_diag(Disk(0, 5).M, [[1.0]]))  # the same


def test_general_region_matches_disk():
    D = Disk(-1.0, 3.0)
    G = LMIRegion.from_matrices(D.N, D.M)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-5, 3, 50) + 1j * rng.uniform(-4, 4, 50)
    np.testing.assert_array_equal(G.contains(pts), D.contains(pts))
    lo, hi = G.real_interval()
    assert lo == pytest.approx(-4.0, abs=1e-9) and hi == pytest.approx(2.0, abs=1e-9)


def test_bad_region_parameters():
    with pytest.raises(ValueError, match="Disk radius must be finite and > 0"):
        Disk(0, 0)
    with pytest.raises(ValueError, match="Disk center must be real"):
        Disk(1j, 1)
    with pytest.raises(ValueError, match="Sector theta must satisfy 0 < theta <= pi/2"):
        Sector(2.0)
    with pytest.raises(ValueError, match="N must be a symmetric square matrix"):
        LMIRegion.from_matrices([[0, 1], [0, 0]], np.eye(2))


# --- Lemma 3.4.1 on the thesis' cases -----------------------------------------------------------

@pytest.fixture(scope="module")
def glucose_lmi(glucose_case, glucose_design):
    eso = ESO(glucose_case.model, 2)
    return eso, lmi_observer_gain(eso, glucose_design.K, Disk(0, 0.5))


def test_glucose_disk_05_feasible_and_certified(glucose_lmi):
    eso, res = glucose_lmi
    assert all(z in Disk(0, 0.5) for z in res.eigenvalues)
    _certify(eso, res)
    # alpha delta is tiny here (K carries K_w2 = 4.4e7): about 1.2e-18
    assert 1e-19 < res.alpha_delta < 1e-17


def test_glucose_gain_beside_thesis(glucose_lmi):
    # thesis Sec. 3.6.1: L = [2.55e-9; -4.34e-9; 1.34e-9; 0.935; 0.497; 0.157; 0.0255]. We
    # get about [~1e-9 (three entries); 0.893; 0.501; 0.172; 0.0305] at delta = 0.016 (the
    # optimum sits at the slowest open-loop mode, v3 at -p2 = -0.016, which an observer in
    # this disk leaves almost in place): the same structure (no correction of v1..v3) and
    # the same glucose-chain gains within 20 %; the thesis' delta is not printed.
    _, res = glucose_lmi
    L = res.L.ravel()
    assert np.all(np.abs(L[:3]) < 1e-6)
    np.testing.assert_allclose(L[3:], L_GLUCOSE_THESIS[3:], rtol=0.25)
    assert res.delta == pytest.approx(0.016, rel=0.05)


@pytest.fixture(scope="module")
def oscillator_lmi():
    case = dobsym.examples.delayed_oscillator()
    eso = ESO(case.model, 3)
    Psi = _psi(case.model, 3, 0.5)  # K = Psi(Dt), Dt = h = 0.5 (Sec. 5.3, 5.4)
    return eso, lmi_observer_gain(eso, Psi, Disk(0, 40))


def test_delayed_oscillator_r3_disk_40(oscillator_lmi):
    eso, res = oscillator_lmi
    assert all(z in Disk(0, 40) for z in res.eigenvalues)
    _certify(eso, res)
    # thesis Sec. 5.4 reports delta alpha = 6.87e5; the delta search here finds about
    # 1.16e6 (delta ~ 5.7-6.4). The thesis' printed L itself certifies about 8.5e5 with the
    # same K = Psi(0.5) when P alone is optimized, so its 6.87e5 is not the optimum.
    assert res.alpha_delta >= ALPHA_DELTA_OSCILLATOR_THESIS


def test_maglev_fixed_delta_certified(maglev_case, maglev_design):
    eso = ESO(maglev_case.model, 2)
    res = lmi_observer_gain(eso, maglev_design.K, Disk(0, 40), delta=5.0)
    assert res.delta == 5.0
    _certify(eso, res)


def test_maglev_delta_search_certified(maglev_case, maglev_design):
    eso = ESO(maglev_case.model, 2)
    res = lmi_observer_gain(eso, maglev_design.K, Disk(0, 40))
    _certify(eso, res)
    fixed = lmi_observer_gain(eso, maglev_design.K, Disk(0, 40), delta=1.0)
    assert res.alpha_delta > fixed.alpha_delta


def test_half_plane_and_sector_region():
    G = DisturbedModel(A=[[0, 1], [0, 0]], Bu=[0, 1], Bw=[0, 1], Cy=[1, 0])
    eso = ESO(G, 1)
    region = HalfPlane(1.0) & Sector(math.pi / 4) & Disk(0, 10)
    res = lmi_observer_gain(eso, np.eye(4), region, delta=0.5)
    _certify(eso, res)
    res2 = lmi_observer_gain(eso, np.eye(4), region)
    _certify(eso, res2)
    assert res2.alpha_delta >= res.alpha_delta * (1 - 1e-6)


def test_no_unverified_solution_near_the_boundary():
    # Disk(-10, 1) with delta close to 11 leaves a sliver: either a certified result or an error
    eso = ESO(DisturbedModel(A=[[-1]], Bu=[1], Bw=[1]), 0)
    for d in (10.5, 10.9, 10.99):
        try:
            res = lmi_observer_gain(eso, [[1, 0]], Disk(-10, 1), delta=d)
        except (SolverError, DesignError):
            continue
        _certify(eso, res)


# --- the ball (3.21) in simulation -------------------------------------------------------------

def test_bound_3_21_holds_in_simulation(oscillator_lmi):
    # w = 3 sin(0.5 t) (thesis Sec. 5.4): |w^{(4)}| <= eps = 3 * 0.5^4
    eso, res = oscillator_lmi
    Om, amp = 0.5, 3.0
    eps = amp * Om**4
    ball = res.bound(eps)
    assert ball == pytest.approx(eps / math.sqrt(2 * res.alpha * res.delta))
    n = eso.n
    A, B, Bu, L = eso.model.A, eso.model.Bw, eso.model.Bu, res.L
    F = eso.A - L @ eso.C
    Kfsa = np.array([[45.0, 18.0]])  # (5.19) without the delay: keeps x bounded

    def rhs(t, s):
        x, eh = s[:n], s[n:]
        w = amp * math.sin(Om * t)
        u = -Kfsa @ x
        y = x  # Cy = I
        return np.concatenate([A @ x + Bu @ u + B[:, 0] * w, F @ eh + eso.Bu @ u + L @ y])

    def eta(t, x):
        ws = [amp * math.sin(Om * t), amp * Om * math.cos(Om * t),
              -amp * Om**2 * math.sin(Om * t), -amp * Om**3 * math.cos(Om * t)]
        return np.concatenate([x, ws])

    t = np.linspace(0, 12, 1201)
    s0 = np.zeros(n + eso.l)  # x(0) = 0, eta_hat(0) = 0: e_eta(0) = eta(0)
    sol = scipy.integrate.solve_ivp(rhs, (0, 12), s0, t_eval=t, method="DOP853", rtol=1e-10,
                                    atol=1e-12)
    err = np.array([eta(tk, sol.y[:n, k]) - sol.y[n:, k] for k, tk in enumerate(t)])
    Ke = np.linalg.norm(err @ res.K.T, axis=1)
    # the Lyapunov envelope of Lemma 3.4.1 at every instant:
    # ||K e||^2 <= V/alpha <= (e^{-2 delta t} V(0) + eps^2 / (2 delta)) / alpha
    V0 = err[0] @ res.P @ err[0]
    env = np.sqrt((np.exp(-2 * res.delta * t) * V0 + eps**2 / (2 * res.delta)) / res.alpha)
    assert np.all(Ke <= env * (1 + 1e-6) + 1e-12)
    assert Ke[0] > 10 * ball  # starts outside the ball ...
    tail = t > 3.0
    assert np.all(Ke[tail] <= ball)  # ... enters it and stays
    assert np.max(Ke[tail]) > 1e-3 * ball  # and the ball is not vacuous


# --- bad input --------------------------------------------------------------------------------

def test_bad_inputs(glucose_case, glucose_design):
    eso = ESO(glucose_case.model, 2)
    with pytest.raises(ValueError, match=r"K must have 7 columns \(l = 7\); got shape \(1, 6\)"):
        lmi_observer_gain(eso, glucose_design.K[:, :6], Disk(0, 0.5), delta=0.01)
    with pytest.raises(ValueError, match="K must be nonzero"):
        lmi_observer_gain(eso, np.zeros((1, 7)), Disk(0, 0.5), delta=0.01)
    with pytest.raises(ValueError, match="delta must be finite and > 0"):
        lmi_observer_gain(eso, glucose_design.K, Disk(0, 0.5), delta=0.0)
    with pytest.raises(DesignError, match="delta = 0.6 is not achievable in this region"):
        lmi_observer_gain(eso, glucose_design.K, Disk(0, 0.5), delta=0.6)
    with pytest.raises(DesignError, match="needs a region bounded on the left"):
        lmi_observer_gain(eso, glucose_design.K, HalfPlane(0.01))
    with pytest.raises(TypeError, match="region must be an LMIRegion"):
        lmi_observer_gain(eso, glucose_design.K, (0, 0.5), delta=0.01)


def test_bound_argument():
    eso = ESO(DisturbedModel(A=[[-1]], Bu=[1], Bw=[1]), 0)
    res = lmi_observer_gain(eso, [[1, 0]], Disk(-5, 4), delta=1.0)
    assert res.bound(0.0) == 0.0
    with pytest.raises(ValueError, match="eps must be finite and >= 0"):
        res.bound(-1.0)


@pytest.mark.parametrize("delta", [None, 1.0])
def test_region_in_the_right_half_plane_is_a_design_error(delta):
    # no decay rate delta > 0 of (3.20a) exists in a region with Re z > 4 (the delta search
    # used to surface cvxpy's raw "Parameter value must be nonnegative")
    eso = ESO(DisturbedModel(A=[[-1]], Bu=[1], Bw=[1]), 0)
    with pytest.raises(DesignError, match=r"the region Disk\(center=5\.0, radius=1\.0\) lies "
                                          r"in the right half-plane"):
        lmi_observer_gain(eso, [[1, 0]], Disk(5, 1), delta=delta)


def test_error_kinds():
    eso = ESO(DisturbedModel(A=[[-1]], Bu=[1], Bw=[1]), 0)
    with pytest.raises(OptionError, match="delta must be finite and > 0"):
        lmi_observer_gain(eso, [[1, 0]], Disk(-5, 4), delta=-1.0)
    with pytest.raises(dobsym.ModelError, match="K must be nonzero"):
        lmi_observer_gain(eso, [[0, 0]], Disk(-5, 4), delta=1.0)
    with pytest.raises(ArgumentTypeError, match="region must be an LMIRegion"):
        lmi_observer_gain(eso, [[1, 0]], "disk", delta=1.0)
    with pytest.raises(ArgumentTypeError, match="eso must be an ESO"):
        lmi_observer_gain("eso", [[1, 0]], Disk(-5, 4), delta=1.0)


# --- answers judged by their re-check, not their status ----------------------------------------

def _readme_motor(seed: int | None = None) -> DisturbedModel:
    # The README's DC motor (not in the thesis): J = 0.01, b = 0.1, K = 0.01, R = 1, L = 0.5;
    # load torque and a voltage disturbance; angle and current measured. With clarabel 0.11
    # every delta of the search used to end "optimal_inaccurate" on an AMD EPYC and the design
    # was refused, whatever the BLAS kernel.
    G = DisturbedModel(A=[[0, 1, 0], [0, -10, 1], [0, -0.02, -2]], Bu=[[0], [0], [2]],
                       Bw=[[0, 0], [-100, 0], [0, 2]], Cy=[[1, 0, 0], [0, 0, 1]])
    return G if seed is None else _roundoff.perturbed_model(G, seed)


@pytest.mark.numerics
@pytest.mark.parametrize("seed", [None, 1, 2])
def test_dc_motor_gets_a_certified_gain_also_with_perturbed_data(seed):
    G = _readme_motor(seed)
    design = dobsym.dobc(G, 1e-3, r=1)
    eso = ESO(G, 1)
    res = lmi_observer_gain(eso, design.K, Disk(0, 60))
    _certify(eso, res)
    print(f"seed {seed}: delta {res.delta:.4g}, alpha {res.alpha:.4g}, status {res.status}, "
          f"{res.solver} ({res.attempt}); margins {res.margins}")
    assert 0 < res.delta < 60


def _corrupt_solves(monkeypatch, which):
    """Make every cvxpy solve by a solver in ``which`` return P = -P with status "optimal":
    an answer that the re-check must refuse whatever its status."""
    import cvxpy as cp

    real = cp.Problem.solve
    calls = []

    def solve(self, *args, **kw):
        out = real(self, *args, **kw)
        solver = kw.get("solver")
        calls.append(solver)
        if solver in which:
            for v in self.variables():
                if v.value is not None and v.ndim == 2 and v.shape[0] == v.shape[1]:
                    v.value = -v.value
            self._status = "optimal"
        return out

    monkeypatch.setattr(cp.Problem, "solve", solve)
    return calls


def test_an_answer_failing_the_recheck_is_refused_whatever_its_status(monkeypatch):
    G = DisturbedModel(A=[[0, 1], [0, 0]], Bu=[0, 1], Bw=[0, 1], Cy=[1, 0])
    eso = ESO(G, 1)
    calls = _corrupt_solves(monkeypatch, ("CLARABEL", "SCS"))
    with pytest.raises(SolverError, match="passes the re-check") as err:
        lmi_observer_gain(eso, np.eye(4), Disk(-5, 4), delta=0.5)
    # every attempt was taken before refusing: Clarabel, tight Clarabel and SCS, each under
    # the three candidate scalings
    assert calls == ["CLARABEL"] * 6 + ["SCS"] * 3
    assert "optimal, not positive definite" in str(err.value) and "scs:" in str(err.value)


def test_the_result_names_the_attempt_that_gave_it(monkeypatch):
    G = DisturbedModel(A=[[0, 1], [0, 0]], Bu=[0, 1], Bw=[0, 1], Cy=[1, 0])
    eso = ESO(G, 1)
    plain = lmi_observer_gain(eso, np.eye(4), Disk(-5, 4), delta=0.5)
    _certify(eso, plain)
    assert plain.solver == "CLARABEL" and plain.attempt == "clarabel"
    calls = _corrupt_solves(monkeypatch, ("CLARABEL",))  # every Clarabel answer is refused
    res = lmi_observer_gain(eso, np.eye(4), Disk(-5, 4), delta=0.5)
    _certify(eso, res)
    assert res.solver == "SCS" and res.attempt == "scs" and "SCS" in calls
    # SCS, asked for a larger strictness margin (1e-4) at looser tolerances, certifies about
    # the same alpha as Clarabel (measured 0.6605 vs 0.6625)
    assert res.alpha == pytest.approx(plain.alpha, rel=0.01)
