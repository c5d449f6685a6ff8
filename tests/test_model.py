"""DisturbedModel (2.7)/(2.8)/(5.1) and linearize()."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import dobsym
from dobsym import DisturbedModel, ModelError

A2 = [[0.0, 1.0], [-2.0, -3.0]]


def test_sizes_defaults_and_vectors():
    G = DisturbedModel(A2, Bu=[0, 1], Bw=[[1, 0], [0, 1]], Cy=[1, 0])
    assert (G.n, G.m, G.q, G.p, G.nz) == (2, 1, 2, 1, 2)
    assert G.Bu.shape == (2, 1) and G.Cy.shape == (1, 2)
    np.testing.assert_array_equal(G.Cz, np.eye(2))
    assert G.delay == 0.0
    G1 = DisturbedModel(1.0, 1.0, 1.0)  # scalar system
    assert (G1.n, G1.m, G1.q, G1.p) == (1, 1, 1, 1)
    # n = 1 with two inputs given as a 1-D vector: the only reading is a row (1, 2)
    assert DisturbedModel([[1.0]], [1.0, 2.0], 1.0).Bu.shape == (1, 2)


def test_immutable_and_repr():
    G = DisturbedModel(A2, [0, 1], [0, 1], delay=0.3)
    with pytest.raises(AttributeError, match="immutable"):
        G.A = np.eye(2)
    with pytest.raises(ValueError):
        G.A[0, 0] = 5.0  # read-only array
    text = repr(G)
    assert "DisturbedModel(n=2, m=1, q=1, p=2, nz=2, delay=0.3" in text and "Bw=" in text
    G2 = G.replace(delay=0.0)
    assert G2.delay == 0.0 and G.delay == 0.3 and G2 != G
    assert G2 == DisturbedModel(A2, [0, 1], [0, 1])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"A": [[1, 2, 3], [4, 5, 6]]}, r"A must be square; got shape \(2, 3\)"),
        ({"A": np.zeros((2, 2, 2))}, r"A must be 2-D"),
        ({"A": [[np.nan, 0], [0, 1]]}, r"A must be finite"),
        ({"A": [[1j, 0], [0, 1]]}, r"A must be real"),
        ({"A": [["a", "b"], ["c", "d"]]}, r"A must be a real matrix of numbers"),
        ({"Bu": np.ones((3, 1))}, r"Bu must have 2 rows \(n = 2\); got shape \(3, 1\)"),
        ({"Bu": [1, 2, 3]}, r"Bu must have 2 rows \(n = 2\); got a 1-D vector of length 3"),
        ({"Bw": np.ones((1, 1))}, r"Bw must have 2 rows \(n = 2\); got shape \(1, 1\)"),
        ({"Bw": [[np.inf], [0]]}, r"Bw must be finite"),
        ({"Cy": np.ones((1, 3))}, r"Cy must have 2 columns \(n = 2\); got shape \(1, 3\)"),
        ({"Cz": [1, 2, 3]}, r"Cz must have 2 columns \(n = 2\); got a 1-D vector of length 3"),
        ({"delay": -0.1}, r"delay must be finite and >= 0"),
        ({"delay": "soon"}, r"delay must be a real number"),
        ({"Bu": np.zeros((2, 0))}, r"Bu must have at least one column"),
    ],
)
def test_bad_input_names_the_matrix(kwargs, match):
    args = {"A": A2, "Bu": [0, 1], "Bw": [0, 1]}
    args.update(kwargs)
    with pytest.raises(ModelError, match=match):
        DisturbedModel(**args)


def test_model_error_is_value_error():
    assert issubclass(ModelError, ValueError)
    assert issubclass(dobsym.DesignError, ValueError)
    assert issubclass(dobsym.SolverError, RuntimeError)


def test_linearize_pendulum_with_disturbance():
    # x = [theta, omega]; omega' = -sin(theta) - c omega + u + w; y = theta; z = [theta, omega]
    def f(x, u, w):
        return ca.vertcat(x[1], -ca.sin(x[0]) - 0.5 * x[1] + u + 2 * w)

    lin = dobsym.linearize(f, [np.pi, 0.0], [0.0], [0.0], g=lambda x: x[0])
    np.testing.assert_allclose(lin.model.A, [[0, 1], [1, -0.5]], atol=1e-12)
    np.testing.assert_allclose(lin.model.Bu, [[0], [1]])
    np.testing.assert_allclose(lin.model.Bw, [[0], [2]])
    np.testing.assert_allclose(lin.model.Cy, [[1, 0]])
    assert lin.residual_norm < 1e-12


def test_linearize_rejects_non_equilibrium_unless_allowed():
    def f(x, u, w):
        return ca.vertcat(x[1], -ca.sin(x[0]) + u + w)

    with pytest.raises(ModelError, match=r"not an equilibrium.*largest in state 1"):
        dobsym.linearize(f, [0.3, 0.0], [0.0], [0.0])
    lin = dobsym.linearize(f, [0.3, 0.0], [0.0], [0.0], allow_non_equilibrium=True)
    np.testing.assert_allclose(lin.residual, [0.0, -np.sin(0.3)])
    np.testing.assert_allclose(lin.model.A, [[0, 1], [-np.cos(0.3), 0]])


def test_linearize_with_casadi_function_and_bad_sizes():
    x, u, w = ca.SX.sym("x", 2), ca.SX.sym("u"), ca.SX.sym("w")
    F = ca.Function("f", [x, u, w], [ca.vertcat(x[1], -x[0] + u + w)])
    lin = dobsym.linearize(F, [0, 0], [0])  # w0 size from the Function
    assert lin.model.q == 1
    msg = r"gives x 3 entries but the casadi.Function f takes x of shape \(2, 1\)"
    with pytest.raises(ModelError, match=msg):
        dobsym.linearize(F, [0, 0, 0], [0], [0])
    with pytest.raises(ModelError, match="give w0"):
        dobsym.linearize(lambda x, u, w: x, [0.0], [0.0])
