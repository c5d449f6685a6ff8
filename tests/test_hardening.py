"""Issue 12: no silent non-finite designs, no false rank diagnoses, no raw library errors.

Class 2: every designed matrix is checked finite and a failure is a DesignError naming the
quantity (generate_c refuses a step with non-finite constants). Class 3: the stabilizability,
detectability and observability tests are scale-aware (badly scaled but valid plants pass, truly
deficient ones still name the mode). Class 7: strings, complex numbers and other wrong kinds of
input give a dobsym error naming the argument.
"""

from __future__ import annotations

import dataclasses
import warnings

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import dobsym
from dobsym import ESO, DesignError, DisturbedModel, ModelError
from dobsym.feedback._dobc import check_detectable, check_stabilizable, uncontrollable_block


@pytest.fixture(scope="module")
def scalar():
    """x' = x + u + w (Sec. 4.4), its r = 0 DOBC, ESO and bandwidth gain."""
    model = DisturbedModel([[1.0]], [[1.0]], [[1.0]])
    eso = ESO(model, 0)
    return model, dobsym.dobc(model, 1.0, r=0), eso, eso.bandwidth(20.0)


# --- class 2: silent non-finite results -----------------------------------------------------


def test_huge_sample_time_is_a_design_error(scalar):
    _, design, eso, L = scalar
    with pytest.raises(DesignError, match=r"the sampled ESO \(3.17a\) is not finite"):
        dobsym.controller(design, eso, L, Ts=1e300)


def test_unstable_observer_over_a_long_sample_time(scalar):
    _, design, eso, _ = scalar
    unstable = eso.place([3.0, 4.0])  # any location is placed; this observer diverges
    with pytest.raises(DesignError, match=r"sampled ESO .* not finite"):
        dobsym.controller(design, eso, unstable, Ts=500.0)


def test_dobp_unstable_long_horizon_names_the_prediction_matrices():
    G = DisturbedModel([[5.0]], [[1.0]], [[1.0]], delay=1000.0)
    with pytest.raises(DesignError, match=r"the prediction matrices \(5.8\) is not finite"):
        dobsym.dobp(G, 1000.0, r=1)


def test_baseline_predictors_refuse_an_overflowing_phi():
    # these used scipy's expm directly and carried an infinite Phi = e^{A Dt}
    G = DisturbedModel([[5.0]], [[1.0]], [[1.0]], delay=1000.0)
    with pytest.raises(DesignError, match=r"Phi = e\^\{A Dt\} of the predictor .* not finite"):
        dobsym.lechappe_predictor(G, 1000.0)
    with pytest.raises(DesignError, match=r"not finite"):
        dobsym.sanz_predictor(G, 999.0, r=0)


def test_dobc_refuses_a_non_finite_are_solution(monkeypatch):
    G = DisturbedModel([[1.0]], [[1.0]], [[1.0]])

    def nan_are(*args, **kwargs):
        return np.full((1, 1), np.nan)

    monkeypatch.setattr(scipy.linalg, "solve_continuous_are", nan_are)
    with pytest.raises(DesignError, match=r"the ARE \(3.2\): the designed S is not finite"):
        dobsym.dobc(G, 1.0)


def _poisoned(ctrl: dobsym.Controller) -> dobsym.Controller:
    """The controller with a NaN gain inside its step and law (what an overflowed design gave)."""
    l, p, m = ctrl.eso.l, ctrl.eso.p, ctrl.eso.m
    eta, y, u = ca.SX.sym("eta", l), ca.SX.sym("y", p), ca.SX.sym("u_prev", m)
    u_raw = ca.mtimes(ca.DM(np.full((m, l), np.nan)), eta)
    args, names = [eta, y, u], ["eta", "y", "u_prev"]
    step = ca.Function("dobc_step", args, [eta + y[0], u_raw], names, ["eta_next", "u"])
    law = ca.Function("dobc_law", args, [u_raw], names, ["u_raw"])
    return dataclasses.replace(ctrl, step=step, law=law)


def test_generate_c_refuses_non_finite_constants(scalar, tmp_path):
    _, design, eso, L = scalar
    bad = _poisoned(dobsym.controller(design, eso, L, Ts=0.01))
    with pytest.raises(DesignError, match=r"generate_c: the controller step has non-finite "
                                          r"constants \(d u_raw / d eta"):
        dobsym.generate_c(bad, tmp_path / "pkg")
    assert not (tmp_path / "pkg").exists()
    with pytest.raises(DesignError, match=r"sampled_loop: the controller step has non-finite"):
        bad.sampled_loop()


def test_finite_designs_are_unchanged(scalar):
    # the checks add nothing to a valid design: Sec. 4.4, L = [41, 400]^T for omega_o = 20
    _, design, eso, L = scalar
    ctrl = dobsym.controller(design, eso, L, Ts=0.01)
    assert L.L.ravel().round(9).tolist() == [41.0, 400.0]
    ctrl.check_finite("test")
    assert ctrl.sampled_loop().stable


# --- class 3: false diagnoses ----------------------------------------------------------------


def _stiff_chain(n: int = 5) -> DisturbedModel:
    """A chain x_i' = -10^(2i) x_i + 10^(2i+1) x_{i+1} driven at the end, measured at the top:
    modes from -1 to -1e8 and couplings from 10 to 1e7."""
    A = (np.diag([-(10.0 ** (2 * i)) for i in range(n)])
         + np.diag([10.0 ** (2 * i + 1) for i in range(n - 1)], 1))
    e = np.eye(n)
    return DisturbedModel(A, e[:, -1:], e[:, :1], Cy=e[:1], Cz=e[:1])


def _scaled_maglev(state: int, factor: float) -> DisturbedModel:
    """MAGLEV (Sec. 3.5) with one state in other units: x_state -> factor x_state."""
    G = dobsym.examples.maglev().model
    T = np.eye(3)
    T[state, state] = factor
    Ti = np.linalg.inv(T)
    return DisturbedModel(T @ G.A @ Ti, T @ G.Bu, T @ G.Bw, Cy=G.Cy @ Ti, Cz=G.Cz @ Ti)


SCALED = {
    "widely spread modes": (DisturbedModel(np.diag([1.0, -1e9]), [[1.0], [1.0]],
                                           [[1.0], [0.0]]), 1),
    "stiff chain": (_stiff_chain(), 0),
    "maglev x3 in micro-units": (_scaled_maglev(2, 1e6), 2),
    "maglev x1 in micro-units": (_scaled_maglev(0, 1e6), 2),
}


@pytest.mark.parametrize("name", list(SCALED))
def test_badly_scaled_valid_plants_pass(name):
    G, r = SCALED[name]
    S = scipy.linalg.solve_continuous_are(G.A, G.Bu, G.Cz.T @ G.Cz, np.eye(G.m))
    assert np.all(np.isfinite(S))  # the ARE solves fine: the plant is valid
    design = dobsym.dobc(G, 1.0, r=r)
    assert np.all(np.linalg.eigvals(design.Acl).real < 0)
    assert design.are_residual < 1e-8
    eso = ESO(G, r)  # observable: no DesignError
    assert eso.l == G.n + (r + 1) * G.q


@pytest.mark.parametrize("name", list(SCALED))
def test_rank_tests_on_badly_scaled_plants(name):
    # each of these was declared "not stabilizable", "not detectable" or "not observable" by the
    # former per-mode PBH test, whose threshold was 1e-9 of the largest norm (1e9 here)
    G, _ = SCALED[name]
    check_stabilizable(G.A, G.Bu)
    check_detectable(G.A, G.Cz)
    assert uncontrollable_block(G.A, G.Bu).shape == (0, 0)  # controllable, in fact
    assert uncontrollable_block(G.A.T, G.Cy.T).shape == (0, 0)  # and observable


def _rotated(diag: list[float], B: np.ndarray, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    Q = np.linalg.qr(np.random.default_rng(seed).standard_normal((len(diag), len(diag))))[0]
    return Q @ np.diag(diag) @ Q.T, Q @ B


UNSTABILIZABLE = {
    # (A, Bu) with the mode that no input reaches, among modes spread over 9 decades
    "diagonal": (np.diag([3.0, -1e9]), np.array([[0.0], [1.0]]), "3"),
    "rotated": (*_rotated([3.0, -1e9, -1.0], np.array([[0.0], [1.0], [1.0]])), "3"),
    "oscillatory pair": (scipy.linalg.block_diag([[1e-3, 2.0], [-2.0, 1e-3]], -1e8),
                         np.array([[0.0], [0.0], [1.0]]), r"0\.001[+-]2j"),
}


@pytest.mark.parametrize("name", list(UNSTABILIZABLE))
def test_truly_unstabilizable_plants_name_the_mode(name):
    A, Bu, mode = UNSTABILIZABLE[name]
    G = DisturbedModel(A, Bu, np.ones((A.shape[0], 1)))
    with pytest.raises(DesignError, match=rf"\(A, Bu\) is not stabilizable.*lambda = {mode}"):
        dobsym.dobc(G, 1.0)


def test_truly_undetectable_plants_name_the_mode():
    cases = [
        (np.diag([2.0, -1e9]), [[0.0, 1.0]], "2"),
        (np.diag([-1e-6, 1e6, 5.0]), [[1.0, 1.0, 0.0]], "5"),
        (_stiff_chain().A.T, [[1.0, 0, 0, 0, 0]], None),  # detectable: every mode is stable
    ]
    for A, Cz, mode in cases:
        G = DisturbedModel(A, np.eye(A.shape[0]), np.ones((A.shape[0], 1)), Cz=Cz)
        if mode is None:
            dobsym.dobc(G, 1.0)
            continue
        with pytest.raises(DesignError, match=rf"\(A, Cz\) is not detectable.*lambda = {mode}"):
            dobsym.dobc(G, 1.0)


def test_truly_unobservable_esos_name_the_mode():
    # a stable state mode at -1e6 that y does not see, beside one at -1 that it does
    G1 = DisturbedModel(np.diag([-1.0, -1e6]), [[1.0], [1.0]], [[1.0], [0.0]], Cy=[[1.0, 0.0]])
    with pytest.raises(DesignError, match=r"not observable \(Assumption 3.3\).*lambda = "
                                          r"-1e\+06.*state mode"):
        ESO(G1, 1)
    # a disturbance entering a state the output does not see (r = 2: a triple mode at 0)
    G2 = DisturbedModel(np.diag([-1e-4, -1e4]), [[1.0], [1.0]], [[0.0], [1.0]], Cy=[[1.0, 0.0]])
    with pytest.raises(DesignError, match=r"lambda = -10000.*state mode"):
        ESO(G2, 2)
    # two disturbances on one measured state: their sum is seen, their difference is not
    G3 = DisturbedModel([[-1e3]], [[1.0]], [[1.0, 1.0]])
    with pytest.raises(DesignError, match=r"lambda = 0\+0j.*disturbance mode"):
        ESO(G3, 1)


def test_observability_is_one_decomposition_for_large_models():
    # n = 300: a PBH SVD per eigenvalue took seconds; the staircase is one O(l^3) pass
    rng = np.random.default_rng(0)
    n = 300
    A = rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
    G = DisturbedModel(A, rng.standard_normal((n, 2)), rng.standard_normal((n, 1)),
                       Cy=rng.standard_normal((3, n)))
    assert ESO(G, 1).l == n + 2


# --- class 7: raw library errors -------------------------------------------------------------


@pytest.mark.parametrize("call, message", [
    (lambda: DisturbedModel(A="abc", Bu=[1.0], Bw=[1.0]),
     r"A must be a real matrix of numbers; got the string 'abc'"),
    (lambda: DisturbedModel(A=None, Bu=[1.0], Bw=[1.0]), r"A must be a real matrix of numbers"),
    (lambda: DisturbedModel(A=[[1.0]], Bu={"u": 1}, Bw=[1.0]),
     r"Bu must be a real matrix of numbers"),
    (lambda: DisturbedModel(A=[[1j]], Bu=[1.0], Bw=[1.0]), r"A must be real; got complex"),
    (lambda: DisturbedModel(A=[[1.0]], Bu=[1.0], Bw=[1.0], delay=np.complex128(1j)),
     r"delay must be a real number"),
])
def test_model_inputs_of_the_wrong_kind(call, message):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning on the way
        with pytest.raises(ModelError, match=message):
            call()


def test_design_inputs_of_the_wrong_kind(scalar):
    model, design, eso, L = scalar
    cases = [
        (lambda: dobsym.dobc(model, gamma="x"), r"gamma must be a positive real number"),
        (lambda: dobsym.dobc(model, 1.0, R="a"), r"R must be a real matrix of numbers"),
        (lambda: dobsym.dobc(model, 1.0, disturbance_bandwidth="fast"),
         r"disturbance_bandwidth must be a real number"),
        (lambda: design.truncation_bound("x"), r"eps must be a real number"),
        (lambda: design.u([1j], [0.0]), r"x_hat must be real; got complex"),
        (lambda: design.u([0.0], "w"), r"w_hat_r must be a real vector of numbers"),
        (lambda: eso.place("abc"), r"poles must be a vector of complex numbers"),
        (lambda: eso.place(["-1", "-2"]), r"poles must be a vector of complex numbers"),
        (lambda: eso.bandwidth("x"), r"omega_o must be a real number"),
        (lambda: dobsym.controller(design, eso, L, Ts="0.01"), r"Ts must be a real number"),
        (lambda: dobsym.controller(design, eso, L, Ts=0.01 + 1j), r"Ts must be a real number"),
        (lambda: dobsym.controller(design, eso, L, Ts=0.01, u_min=1j),
         r"u_min must be real; got complex"),
        (lambda: dobsym.controller(design, eso, L, Ts=0.01, u_max="high"),
         r"u_max must be a real vector of numbers"),
        (lambda: dobsym.dobp(model, "x", r=0), r"horizon must be a real number >= 0"),
        (lambda: dobsym.ControlHistory([0.0, 1.0], "ab", end=2.0),
         r"values must be a real array of numbers"),
        (lambda: dobsym.ControlHistory.sampled([[1j]], 0.1), r"values must be real"),
    ]
    for call, message in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            with pytest.raises(dobsym.DobsymError, match=message):
                call()


def test_engine_inputs_of_the_wrong_kind(scalar):
    _, design, eso, L = scalar
    ctrl = dobsym.controller(design, eso, L, Ts=0.01)
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    plant = ca.Function("f", [x, u], [x + u])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the imaginary part used to vanish with a warning
        with pytest.raises(ModelError, match=r"x0 must be real; got complex"):
            dobsym.simulate(plant, ctrl, t_final=0.1, x0=[1.0 + 2.0j])
        with pytest.raises(ModelError, match=r"eta_hat0 must be real; got complex"):
            ctrl.initial_state([1j, 0.0])
        with pytest.raises(ModelError, match=r"actuator_min must be real; got complex"):
            dobsym.simulate(plant, ctrl, t_final=0.1, actuator_min=[1j])
    with pytest.raises(ModelError, match=r"actuator_min must not exceed actuator_max"):
        dobsym.simulate(plant, ctrl, t_final=0.1, actuator_min=[1.0], actuator_max=[-1.0])
    with pytest.raises(ModelError, match=r"u_min must not exceed u_max"):
        dobsym.controller(design, eso, L, Ts=0.01, u_min=2.0, u_max=1.0)
