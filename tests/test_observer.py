"""High-order ESO (3.17)-(3.19): augmentation, pole placement, bandwidth, discretization."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.integrate
from hypothesis import given, settings
from hypothesis import strategies as st

import dobsym
from dobsym import ESO, DesignError, DisturbedModel
from dobsym.errors import ArgumentTypeError, OptionError

# thesis Sec. 3.5.3: the printed MAGLEV observer gain (r = 2, "poles approximately at s = -20").
L_MAGLEV_THESIS = np.array([
    [75.98, -634.9, 9.207e-4], [-1.96, 80.75, 1308], [0.001644, -0.9928, 80.7],
    [2464, -0.1201, 0.05615], [0.1273, 2464, -0.8936], [0.09981, 0.5729, 2461],
    [33670, -2.195, 1.155], [2.875, 33680, -15.43], [2.044, 14.36, 33620],
    [1.739e05, -13.21, 8.021], [21.61, 1.74e05, -86.04], [14.13, 117, 1.735e05],
])


@pytest.fixture(scope="module")
def maglev_eso(maglev_case):
    return ESO(maglev_case.model, 2)


@pytest.fixture(scope="module")
def glucose_eso(glucose_case):
    return ESO(glucose_case.model, 2)


@pytest.fixture(scope="module")
def thesis_poles(maglev_eso):
    # The 12 poles "approximately at -20" that the printed L realises (rounded as printed).
    return np.linalg.eigvals(maglev_eso.A - L_MAGLEV_THESIS @ maglev_eso.C)


def _charpoly_rel_error(F: np.ndarray, poles: np.ndarray) -> float:
    got = np.real(np.poly(F))
    want = np.real(np.poly(poles))
    return float(np.max(np.abs(got - want) / np.abs(want)))


def _same_poles(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    a, b = list(a), list(b)
    for z in a:
        d = [abs(z - w) for w in b]
        j = int(np.argmin(d))
        if d[j] > tol:
            return False
        b.pop(j)
    return True


# --- augmentation (3.17)/(3.18) ----------------------------------------------------------------

def test_augmented_matrices_of_3_17(maglev_case, maglev_eso):
    mdl, e = maglev_case.model, maglev_eso
    n, q, r = 3, 3, 2
    assert e.l == n + (r + 1) * q == 12
    np.testing.assert_array_equal(e.A[:n, :n], mdl.A)
    np.testing.assert_array_equal(e.A[:n, n:n + q], mdl.Bw)  # B1 Pi
    np.testing.assert_array_equal(e.A[:n, n + q:], 0)
    np.testing.assert_array_equal(e.A[n:n + r * q, n + q:], np.eye(r * q))  # Upsilon shift
    np.testing.assert_array_equal(e.A[n + r * q:, :], 0)
    np.testing.assert_array_equal(e.Bw[-q:], np.eye(q))
    np.testing.assert_array_equal(e.Bw[:-q], 0)
    np.testing.assert_array_equal(e.C, np.hstack([mdl.Cy, np.zeros((3, 9))]))


def test_bad_r(maglev_case):
    with pytest.raises(ValueError, match="r must be a non-negative integer; got -1"):
        ESO(maglev_case.model, -1)
    with pytest.raises(ValueError, match="r must be a non-negative integer; got 1.5"):
        ESO(maglev_case.model, 1.5)


def test_unobservable_disturbance_names_the_mode():
    # the disturbance enters an unmeasured state that does not reach y: x2' = w, y = x1
    G = DisturbedModel(A=[[-1, 0], [0, -2]], Bu=[1, 0], Bw=[0, 1], Cy=[1, 0])
    with pytest.raises(DesignError, match=r"not observable \(Assumption 3.3\).*lambda = -2"):
        ESO(G, 1)


# --- place: MAGLEV, Sec. 3.5.3 ---------------------------------------------------------------

def test_maglev_decoupled_reproduces_printed_L(maglev_eso, thesis_poles):
    L = maglev_eso.place(thesis_poles, structure="decoupled").L
    F = maglev_eso.error_matrix(L)
    assert np.all(np.linalg.eigvals(F).real < 0)
    assert _same_poles(np.linalg.eigvals(F), thesis_poles, 1e-6 * 20)
    # Block pattern of the printed L: the state rows cancel A's off-diagonal couplings, each
    # disturbance row only reads its own channel.
    A = maglev_eso.model.A
    off = ~np.eye(3, dtype=bool)
    np.testing.assert_allclose(L[:3][off], A[off], rtol=0, atol=1e-12)
    np.testing.assert_allclose(L[:3][off][[0, 2, 3, 5]], L_MAGLEV_THESIS[:3][off][[0, 2, 3, 5]],
                               rtol=0.01)
    for block in range(1, 4):
        rows = L[3 * block:3 * block + 3]
        np.testing.assert_array_equal(rows[off], 0)
    # per channel about 80.7, 2464, 33670, 1.74e5 (the diagonal of each 3 x 3 block)
    for block in range(4):
        ours = np.diag(L[3 * block:3 * block + 3])
        printed = np.diag(L_MAGLEV_THESIS[3 * block:3 * block + 3])
        np.testing.assert_allclose(ours, printed, rtol=0.025)
    # and the printed off-pattern entries are tiny next to the diagonal (<0.4 %): the
    # thesis' L is (nearly) decoupled, like ours
    for block in range(1, 4):
        p = L_MAGLEV_THESIS[3 * block:3 * block + 3]
        assert np.max(np.abs(p[off])) < 4e-3 * np.min(np.abs(np.diag(p)))


def test_maglev_full_places_the_same_poles_but_couples(maglev_eso, thesis_poles):
    L = maglev_eso.place(thesis_poles).L  # structure="full" (Yang-Tits)
    F = maglev_eso.error_matrix(L)
    assert np.all(np.linalg.eigvals(F).real < 0)
    assert _same_poles(np.linalg.eigvals(F), thesis_poles, 1e-6 * 20)
    off = ~np.eye(3, dtype=bool)
    coupling = max(np.max(np.abs(L[3 * b:3 * b + 3][off])) / np.min(np.abs(np.diag(
        L[3 * b:3 * b + 3]))) for b in range(1, 4))
    assert coupling > 0.02  # cross-coupled, unlike the decoupled (exactly 0) and printed (<0.4 %)


def test_decoupled_per_channel_groups(maglev_eso):
    groups = [[-20 + 3j, -20 - 3j, -21, -22], [-18, -19, -20, -21], [-20] * 4]
    L = maglev_eso.place(groups, structure="decoupled").L
    F = maglev_eso.error_matrix(L)
    # channel 2 (the gap) is a chain with all four poles at -20: (s + 20)^4 exactly
    idx = [2, 5, 8, 11]
    np.testing.assert_allclose(np.real(np.poly(F[np.ix_(idx, idx)])), [1, 80, 2400, 32000, 1.6e5],
                               rtol=1e-12)
    assert _charpoly_rel_error(F, np.concatenate(groups)) < 1e-10


def test_full_place_on_siso_glucose(glucose_eso):
    poles = [-0.05, -0.06, -0.07 + 0.01j, -0.07 - 0.01j, -0.08, -0.09, -0.1]
    L = glucose_eso.place(poles).L
    assert L.shape == (7, 1)
    assert _charpoly_rel_error(glucose_eso.error_matrix(L), np.array(poles)) < 1e-9


# --- bandwidth -------------------------------------------------------------------------------

def test_bandwidth_glucose_all_seven_poles_at_one_value(glucose_eso):
    w0 = 0.05  # 1/min
    L = glucose_eso.bandwidth(w0).L
    # (s + w0)^7: compared through the characteristic polynomial (the eigenvalues of a 7-fold
    # pole are ill-conditioned by nature)
    assert _charpoly_rel_error(glucose_eso.error_matrix(L), np.full(7, -w0)) < 1e-9


def test_bandwidth_reproduces_coupled_scalar_gain():
    # thesis Sec. 4.4, (4.14): x' = x + u + w, r = 0, L = [41, 400]^T = both poles at -20
    e = ESO(dobsym.examples.coupled_scalar().model, 0)
    np.testing.assert_allclose(e.bandwidth(20.0).L.ravel(), [41.0, 400.0], rtol=1e-12)


def test_bandwidth_maglev_is_decoupled(maglev_eso):
    L = maglev_eso.bandwidth(20.0).L
    np.testing.assert_allclose(np.diag(L[3:6]), 2400.0)
    np.testing.assert_allclose(np.diag(L[9:]), 1.6e5)
    assert _charpoly_rel_error(maglev_eso.error_matrix(L), np.full(12, -20.0)) < 1e-9


def test_bandwidth_general_mimo():
    # two outputs, a disturbance entering two states: no decoupled structure
    G = DisturbedModel(A=[[0, 1, 0], [0, 0, 1], [-1, -2, -3]], Bu=[0, 0, 1], Bw=[0, 1, 1],
                       Cy=[[1, 0, 0], [0, 1, 1]])
    e = ESO(G, 1)
    with pytest.raises(DesignError, match="structure='decoupled' does not apply"):
        e.place(np.arange(1, 6) * -1.0, structure="decoupled")
    L = e.bandwidth(3.0).L
    assert _charpoly_rel_error(e.error_matrix(L), np.full(5, -3.0)) < 1e-9


# --- bad input -------------------------------------------------------------------------------

def test_bad_poles(maglev_eso, glucose_eso):
    with pytest.raises(ValueError, match="poles must have 12 entries"):
        maglev_eso.place(np.full(11, -20.0))
    with pytest.raises(ValueError, match="closed under complex conjugation"):
        maglev_eso.place([-20 + 1j] + [-20.0 - k for k in range(11)])
    with pytest.raises(ValueError, match="closed under complex conjugation"):
        glucose_eso.place([-1 + 1j, -1 + 1j, -1, -2, -3, -4, -5])
    with pytest.raises(ValueError, match="structure must be one of 'full', 'decoupled'"):
        maglev_eso.place(np.full(12, -20.0), structure="diagonal")
    with pytest.raises(ValueError, match="omega_o must be finite and > 0"):
        maglev_eso.bandwidth(-1.0)


def test_unachievable_structure_or_multiplicity(maglev_eso, glucose_eso):
    with pytest.raises(DesignError, match=r"decoupled' does not apply.*p = 1, n = 4"):
        glucose_eso.place(np.full(7, -0.1), structure="decoupled")
    with pytest.raises(DesignError, match="cannot place the pole -20 12 times with p = 3"):
        maglev_eso.place(np.full(12, -20.0), structure="full")
    G = DisturbedModel(A=[[-1, 0], [0, -2]], Bu=[1, 1], Bw=np.eye(2))  # p = 2, l = 4
    with pytest.raises(DesignError, match="cannot place the pole -1 3 times with p = 2"):
        ESO(G, 0).place([-1, -1, -1, -2])


def test_decoupled_odd_channels_need_real_poles():
    G = DisturbedModel(A=[[-1]], Bu=[1], Bw=[1])  # one channel of size 1 + (r+1) = 3, r = 1
    e = ESO(G, 1)
    L = e.place([-1 + 1j, -1 - 1j, -5], structure="decoupled").L
    assert _charpoly_rel_error(e.error_matrix(L), np.array([-1 + 1j, -1 - 1j, -5])) < 1e-12
    G2 = DisturbedModel(A=-np.eye(2), Bu=[1, 0], Bw=np.eye(2))  # two channels of size 3
    with pytest.raises(DesignError, match="odd size needs a real pole"):
        ESO(G2, 1).place([-1 + 1j, -1 - 1j, -2 + 1j, -2 - 1j, -3 + 1j, -3 - 1j],
                         structure="decoupled")
    with pytest.raises(ValueError, match=r"poles\[1\] must have 3 entries"):
        ESO(G2, 1).place([[-1, -2, -3], [-1, -2]], structure="decoupled")


def test_bad_gain_and_discretization_options(maglev_eso):
    L = maglev_eso.bandwidth(20.0).L
    with pytest.raises(ValueError, match=r"L must have 12 rows \(l = 12\); got shape \(11, 3\)"):
        maglev_eso.rhs_function(L[:11])
    with pytest.raises(ValueError, match="Ts must be finite and > 0; got 0"):
        maglev_eso.discretize(L, 0)
    with pytest.raises(ValueError, match="Ts must be finite and > 0; got -0.1"):
        maglev_eso.discretize(L, -0.1)
    with pytest.raises(ValueError, match="method must be one of 'zoh', 'foh'; got 'tustin'"):
        maglev_eso.discretize(L, 1e-3, method="tustin")


# --- continuous rhs and discrete step --------------------------------------------------------

def test_rhs_function_is_3_17a(maglev_eso):
    L = maglev_eso.bandwidth(20.0).L
    f = maglev_eso.rhs_function(L)
    assert f.name() == "eso_rhs"
    assert f.name_in() == ["eta_hat", "y", "u"] and f.name_out() == ["eta_hat_dot"]
    rng = np.random.default_rng(0)
    eta, y, u = rng.normal(size=12), rng.normal(size=3), rng.normal(size=1)
    want = (maglev_eso.A - L @ maglev_eso.C) @ eta + maglev_eso.Bu @ u + L @ y
    np.testing.assert_allclose(np.asarray(f(eta, y, u)).ravel(), want, rtol=1e-13)


def _integrate(eso, L, eta0, u, y_of_t, Ts):
    F = eso.A - L @ eso.C
    sol = scipy.integrate.solve_ivp(
        lambda t, e: F @ e + eso.Bu @ u + L @ y_of_t(t), (0.0, Ts), eta0, method="DOP853",
        rtol=1e-13, atol=1e-14 * max(1.0, np.max(np.abs(eta0))))
    return sol.y[:, -1]


@pytest.mark.parametrize("case, Ts, w0", [("maglev", 1e-3, 20.0), ("glucose", 5.0, 0.05)])
def test_zoh_step_matches_integrated_observer(case, Ts, w0, maglev_eso, glucose_eso):
    eso = maglev_eso if case == "maglev" else glucose_eso
    L = eso.bandwidth(w0).L
    d = eso.discretize(L, Ts, method="zoh")
    step = d.step_function()
    assert step.name_in() == ["eta", "y", "u_prev"]
    assert step.name_out() == ["eta_next", "eta_hat"]
    rng = np.random.default_rng(1)
    eta_hat0 = rng.normal(size=eso.l)
    y0, u0, y1 = rng.normal(size=eso.p), rng.normal(size=eso.m), rng.normal(size=eso.p)
    zeta0 = eta_hat0  # u_prev = 0 and Gamma_2 = 0 (ZOH): zeta_0 = eta_hat_0
    z1, e0 = (np.asarray(v).ravel() for v in step(zeta0, y0, np.zeros(eso.m)))
    np.testing.assert_allclose(e0, eta_hat0, rtol=1e-15, atol=0)
    # over [0, Ts): u = u0 held, y = y0 held (ZOH); the estimate at Ts is formed with u_prev = u0
    _, e1 = (np.asarray(v).ravel() for v in step(z1, y1, u0))
    want = _integrate(eso, L, eta_hat0, u0, lambda t: y0, Ts)
    scale = max(1.0, np.max(np.abs(want)))
    np.testing.assert_allclose(e1, want, rtol=0, atol=1e-9 * scale)


def test_foh_step_matches_integrated_observer(glucose_eso):
    eso, Ts = glucose_eso, 5.0  # thesis Sec. 3.6.1: FOH, T = 5 min
    L = eso.bandwidth(0.05).L
    d = eso.discretize(L, Ts, method="foh")
    step = d.step_function()
    rng = np.random.default_rng(2)
    eta_hat0 = rng.normal(size=7)
    y0, y1, y2 = rng.normal(size=3)
    u0, u1 = rng.normal(size=2)
    zeta0 = eta_hat0 - d.Gamma_2 @ [y0]  # u_prev = 0
    z1, e0 = (np.asarray(v).ravel() for v in step(zeta0, [y0], [0.0]))
    np.testing.assert_allclose(e0, eta_hat0, rtol=1e-14)
    z2, e1 = (np.asarray(v).ravel() for v in step(z1, [y1], [u0]))
    want1 = _integrate(eso, L, eta_hat0, np.array([u0]),
                       lambda t: np.array([y0 + (y1 - y0) * t / Ts]), Ts)
    np.testing.assert_allclose(e1, want1, rtol=0, atol=1e-9 * max(1, np.max(np.abs(want1))))
    _, e2 = (np.asarray(v).ravel() for v in step(z2, [y2], [u1]))
    want2 = _integrate(eso, L, e1, np.array([u1]),
                       lambda t: np.array([y1 + (y2 - y1) * t / Ts]), Ts)
    np.testing.assert_allclose(e2, want2, rtol=0, atol=1e-9 * max(1, np.max(np.abs(want2))))


# --- properties on random systems ------------------------------------------------------------

@st.composite
def _decoupled_systems(draw):
    n = draw(st.integers(1, 3))
    r = draw(st.integers(0, 2))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    A = rng.normal(size=(n, n))
    Bw = np.diag(rng.uniform(0.5, 2.0, size=n) * rng.choice([-1, 1], size=n))
    Cy = np.eye(n) + 0.3 * rng.normal(size=(n, n))
    poles = -rng.uniform(0.5, 5.0, size=n * (r + 2))
    return DisturbedModel(A, rng.normal(size=(n, 1)), Bw, Cy=Cy), r, poles


@settings(max_examples=25, deadline=None)
@given(_decoupled_systems())
def test_property_decoupled_places_requested_poles(sys_):
    G, r, poles = sys_
    e = ESO(G, r)
    L = e.place(poles, structure="decoupled").L
    assert _charpoly_rel_error(e.error_matrix(L), poles) < 1e-7
    L2 = e.bandwidth(2.0).L
    assert _charpoly_rel_error(e.error_matrix(L2), np.full(e.l, -2.0)) < 1e-7


def test_casadi_types(maglev_eso):
    assert isinstance(maglev_eso.rhs_function(maglev_eso.bandwidth(20.0)), ca.Function)


def test_full_place_with_shared_real_parts(maglev_eso):
    # several poles with the same real part: sorting complex numbers is not a matching
    poles = np.array([-22.5, -21.2, -19.9, -18.3, -21.5 + 3.6j, -21.5 - 3.6j, -19.9 + 4.8j,
                      -19.9 - 4.8j, -19.9 + 4.4j, -19.9 - 4.4j, -18.9 + 3.2j, -18.9 - 3.2j])
    L = maglev_eso.place(poles).L
    assert _same_poles(np.linalg.eigvals(maglev_eso.error_matrix(L)), poles, 1e-5)


# --- the ObserverGain result: requested and achieved poles, checked in every branch ---------

def _chain(r: int) -> ESO:
    # x' = u + w, y = x: a single-output chain of l = r + 2 integrators
    return ESO(DisturbedModel(A=[[0.0]], Bu=[1.0], Bw=[1.0]), r)


def _gain_cases(maglev_eso, glucose_eso, thesis_poles):
    groups = [[-20 + 3j, -20 - 3j, -21, -22], [-18, -19, -20, -21], [-20] * 4]
    return {
        "full (Yang-Tits, p = 3)": (lambda: maglev_eso.place(thesis_poles), maglev_eso,
                                     thesis_poles, "full"),
        "decoupled": (lambda: maglev_eso.place(thesis_poles, structure="decoupled"),
                      maglev_eso, thesis_poles, "decoupled"),
        "decoupled groups": (lambda: maglev_eso.place(groups, structure="decoupled"),
                             maglev_eso, np.concatenate(groups), "decoupled"),
        "bandwidth (decoupled)": (lambda: maglev_eso.bandwidth(20.0), maglev_eso,
                                  np.full(12, -20.0), "bandwidth"),
        "bandwidth (p = 1)": (lambda: glucose_eso.bandwidth(0.05), glucose_eso,
                              np.full(7, -0.05), "bandwidth"),
        "single output (Ackermann)": (
            lambda: glucose_eso.place([-0.05, -0.06, -0.07 + 0.01j, -0.07 - 0.01j, -0.08,
                                       -0.09, -0.1]), glucose_eso,
            np.array([-0.05, -0.06, -0.07 + 0.01j, -0.07 - 0.01j, -0.08, -0.09, -0.1]), "full"),
        "single output, chain r = 4": (lambda: _chain(4).place(-np.arange(1.0, 7.0)), _chain(4),
                                       -np.arange(1.0, 7.0), "full"),
    }


@pytest.mark.parametrize("case", ["full (Yang-Tits, p = 3)", "decoupled", "decoupled groups",
                                  "bandwidth (decoupled)", "bandwidth (p = 1)",
                                  "single output (Ackermann)", "single output, chain r = 4"])
def test_gain_carries_requested_and_achieved_poles(case, maglev_eso, glucose_eso,
                                                   thesis_poles):
    make, eso, want, method = _gain_cases(maglev_eso, glucose_eso, thesis_poles)[case]
    gain = make()
    assert isinstance(gain, dobsym.ObserverGain)
    assert gain.method == method
    assert gain.L.shape == (eso.l, eso.p)
    # requested: the poles asked for (as a multiset; "decoupled" deals them to channels)
    assert gain.requested is not None and gain.requested.shape == (eso.l,)
    assert _same_poles(gain.requested, want, 1e-12 * np.max(np.abs(want)))
    # achieved: eig(A_bar - L C_bar) of (3.19), paired entry by entry with requested
    assert _same_poles(gain.eigenvalues, np.linalg.eigvals(eso.error_matrix(gain.L)), 1e-9)
    repeated = np.unique(np.round(want, 9)).size < want.size
    # a k-fold pole is ill-conditioned by nature: compare the characteristic polynomial then
    if repeated:
        assert _charpoly_rel_error(eso.error_matrix(gain.L), want) < 1e-9
    else:
        np.testing.assert_allclose(gain.eigenvalues, gain.requested, rtol=0,
                                   atol=1e-6 * max(1.0, np.max(np.abs(want))))
    assert gain.mismatch == pytest.approx(np.max(np.abs(gain.eigenvalues - gain.requested)))
    for arr in (gain.L, gain.eigenvalues, gain.requested):
        assert not arr.flags.writeable
    with pytest.raises(AttributeError):
        gain.L = np.zeros_like(gain.L)


def test_gain_is_its_L_for_numpy(maglev_eso):
    gain = maglev_eso.bandwidth(20.0)
    np.testing.assert_array_equal(np.asarray(gain), gain.L)
    np.testing.assert_array_equal(np.asarray(gain, dtype=np.float32), gain.L.astype(np.float32))
    first = float(gain.L[0, 0])
    copy = np.array(gain, copy=True)
    copy[0, 0] = first + 1.0  # a copy is writeable, L is untouched
    assert gain.L[0, 0] == first
    np.testing.assert_array_equal(gain @ maglev_eso.C, gain.L @ maglev_eso.C)


def test_gain_repr_shows_method_and_poles():
    gain = ESO(dobsym.examples.coupled_scalar().model, 0).bandwidth(20.0)
    assert repr(gain) == ("ObserverGain(method='bandwidth', L=[[ 41.], [400.]],\n"
                          "  requested=[-20, -20],\n  eigenvalues=[-20, -20])")
    big = _chain(12).bandwidth(1.0)
    assert "<14 x 1 array>" in repr(big) and "(14 in all)" in repr(big)


def test_gain_accepted_wherever_an_L_is(maglev_case, maglev_design, maglev_eso):
    gain = maglev_eso.bandwidth(20.0)
    L = np.array(gain.L)
    np.testing.assert_array_equal(maglev_eso.error_matrix(gain), maglev_eso.error_matrix(L))
    rng = np.random.default_rng(3)
    eta, y, u = rng.normal(size=12), rng.normal(size=3), rng.normal(size=1)
    np.testing.assert_array_equal(np.asarray(maglev_eso.rhs_function(gain)(eta, y, u)),
                                  np.asarray(maglev_eso.rhs_function(L)(eta, y, u)))
    d_gain, d_arr = maglev_eso.discretize(gain, 1e-3), maglev_eso.discretize(L, 1e-3)
    for name in ("L", "Phi", "Gamma_u", "Gamma_1", "Gamma_2"):
        np.testing.assert_array_equal(getattr(d_gain, name), getattr(d_arr, name))
    # a controller built from the result equals the one built from the array
    c_gain = dobsym.controller(maglev_design, maglev_eso, gain, Ts=1e-3)
    c_arr = dobsym.controller(maglev_design, maglev_eso, L, Ts=1e-3)
    np.testing.assert_array_equal(c_gain.L, c_arr.L)
    assert isinstance(c_gain.L, np.ndarray) and not isinstance(c_gain.L, dobsym.ObserverGain)
    for a, b in zip(c_gain.step(eta, y, u), c_arr.step(eta, y, u), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a gain of another ESO is refused, naming L
    other = ESO(maglev_case.model, 1).bandwidth(20.0)
    with pytest.raises(dobsym.ModelError, match=r"L must have 12 rows \(l = 12\); got shape"):
        maglev_eso.error_matrix(other)


def test_single_output_high_order_placement_raises_instead_of_a_wrong_L():
    # r = 12, 14 distinct poles -20, ..., -33 on a single-output chain: the Ackermann gain is
    # exact in exact arithmetic, but its roots are so sensitive to the rounding of L (a
    # Wilkinson-like polynomial, coefficients up to ~1e20) that the achieved poles land up to
    # ~0.5 % off; the placement now says so instead of returning that L
    e = _chain(12)
    poles = -20.0 - np.arange(14.0)
    with pytest.raises(DesignError, match=r"single-output \(Ackermann\) placement missed the "
                                          r"pole -\d+(\.\d+)?: it was placed at"):
        e.place(poles)
    # well-separated poles at the same order are placed (and checked)
    gain = e.place(-np.arange(1.0, 15.0))
    assert gain.mismatch < 1e-6 * 14


def test_repeated_pole_spread_is_tolerated_but_checked():
    # a 14-fold pole: the achieved copies spread by ~13 % around -20 (the k-th root of the
    # rounding error), yet the characteristic polynomial is right; this is not a miss
    e = _chain(12)
    gain = e.bandwidth(20.0)
    assert 0.01 * 20 < gain.mismatch < 2 * 1e-6 ** (1 / 14) * 20
    assert _charpoly_rel_error(e.error_matrix(gain.L), np.full(14, -20.0)) < 1e-9
    assert abs(np.mean(gain.eigenvalues) + 20.0) < 1e-6 * 20


def test_every_branch_checks_what_it_placed(monkeypatch, maglev_eso, glucose_eso):
    import dobsym.observer._eso as obs

    real_decoupled, real_siso = obs._place_decoupled, obs._place_siso

    def off_decoupled(eso, groups):  # a gain whose first chain misses its poles
        L = np.array(real_decoupled(eso, groups))
        L[0, 0] *= 1.01
        return L

    monkeypatch.setattr(obs, "_place_decoupled", off_decoupled)
    with pytest.raises(DesignError, match="missed the pole .*: it was placed at"):
        maglev_eso.place(np.linspace(-18, -23, 12), structure="decoupled")
    with pytest.raises(DesignError, match=r"decoupled construction missed the pole -20 "
                                          r"\(requested 12 times\)"):
        maglev_eso.bandwidth(20.0)
    monkeypatch.setattr(obs, "_place_decoupled", real_decoupled)
    monkeypatch.setattr(obs, "_place_siso", lambda A, C, lam: real_siso(A, C, lam) * 1.001)
    with pytest.raises(DesignError, match="single-output .* missed the pole"):
        glucose_eso.place(-np.linspace(0.05, 0.1, 7))
    monkeypatch.setattr(obs, "_place_siso", lambda A, C, lam: np.full((A.shape[0], 1), np.nan))
    with pytest.raises(DesignError, match="failed: L has NaN or Inf entries"):
        glucose_eso.bandwidth(0.05)


def test_error_kinds_of_place_and_bandwidth(maglev_eso):
    with pytest.raises(dobsym.ModelError, match="poles must have 12 entries"):
        maglev_eso.place(np.full(11, -20.0))
    with pytest.raises(dobsym.ModelError, match="poles must be finite"):
        maglev_eso.place([np.nan] + [-20.0] * 11)
    with pytest.raises(OptionError, match="structure must be one of"):
        maglev_eso.place(np.full(12, -20.0), structure="diagonal")
    with pytest.raises(dobsym.ModelError, match="omega_o must be finite and > 0"):
        maglev_eso.bandwidth(0.0)
    with pytest.raises(ArgumentTypeError, match="model must be a DisturbedModel"):
        ESO("maglev", 2)


def test_one_public_way_and_top_level_names():
    import dobsym.lmi
    import dobsym.observer as obs

    assert "discretize" not in obs.__all__ and "observer_matrix" not in obs.__all__
    assert not hasattr(obs, "discretize")
    assert "ObserverGain" in obs.__all__ and "ObserverGain" in dobsym.__all__
    for name in ("Disk", "HalfPlane", "Sector", "Intersection", "LMIRegion"):
        assert getattr(dobsym, name) is getattr(dobsym.lmi, name) and name in dobsym.__all__
    assert dobsym.ObserverGain is obs.ObserverGain


def test_observer_lmi_is_an_observer_gain():
    from dobsym.lmi import ObserverLMI

    eso = ESO(DisturbedModel(A=[[-1]], Bu=[1], Bw=[1]), 0)
    res = dobsym.lmi_observer_gain(eso, [[1, 0]], dobsym.Disk(-5, 4), delta=1.0)
    assert isinstance(res, ObserverLMI) and isinstance(res, dobsym.ObserverGain)
    assert res.method == "lmi" and res.requested is None and res.mismatch is None
    np.testing.assert_array_equal(np.asarray(res), res.L)
    np.testing.assert_allclose(np.sort_complex(res.eigenvalues),
                               np.sort_complex(np.linalg.eigvals(eso.error_matrix(res))),
                               rtol=1e-12)
    # every ObserverLMI field keeps its name
    for name in ("L", "alpha", "delta", "P", "Y", "K", "region", "eigenvalues", "status",
                 "margins", "scaling", "search"):
        assert hasattr(res, name)
    assert res.alpha_delta == res.alpha * res.delta
