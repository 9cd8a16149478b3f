"""Linear models and their exact discretisation, against ODE integration and quadrature."""

from math import factorial

import numpy as np
import pytest
from scipy.integrate import quad_vec, solve_ivp
from scipy.linalg import expm

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import (
    HOVER_INPUTS,
    HOVER_STATES,
    LinearModel,
    Vehicle,
    constant_velocity_model,
    discretise,
    quadrotor_hover_model,
)

MASS, INERTIA, G = 0.5, np.diag([2.3e-3, 2.3e-3, 4.0e-3]), 9.81


def random_stable_model(seed, n=5, m=2):
    """A = -(S S' + 0.2 I) + K (K skew): eigenvalues in the open left half plane, oscillatory."""
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, n))
    k = rng.normal(size=(n, n))
    return LinearModel(-(s @ s.T) / n - 0.2 * np.eye(n) + (k - k.T), rng.normal(size=(n, m)))


MODELS = {
    "hover": lambda: quadrotor_hover_model(MASS, INERTIA, G),
    "constant_velocity": lambda: constant_velocity_model(3),
    "constant_velocity_2d": lambda: constant_velocity_model(2),
    "random_stable_0": lambda: random_stable_model(0),
    "random_stable_1": lambda: random_stable_model(1, n=4, m=3),
}


@pytest.mark.parametrize("dt", [0.05, 0.25, 1.0])
@pytest.mark.parametrize("name", sorted(MODELS))
def test_discretise_matches_ode_with_constant_input(name, dt):
    model = MODELS[name]()
    assert np.all(np.linalg.eigvals(model.A).real <= 1e-12)
    rng = np.random.default_rng(42)
    x0, u = rng.normal(size=model.n), rng.normal(size=model.m)
    sol = solve_ivp(lambda t, x: model.A @ x + model.B @ u, (0.0, dt), x0, method="DOP853",
                    rtol=1e-10, atol=1e-12)
    phi, gamma = discretise(model, dt)
    np.testing.assert_allclose(phi @ x0 + gamma @ u, sol.y[:, -1], rtol=1e-8, atol=1e-10)

    # Phi and Gamma one column at a time: X' = A X, X(0) = I and G' = A G + B, G(0) = 0.
    n, m = model.n, model.m

    def rhs(t, z):
        z = z.reshape(n, n + m)
        return np.hstack([model.A @ z[:, :n], model.A @ z[:, n:] + model.B]).ravel()

    z0 = np.hstack([np.eye(n), np.zeros((n, m))]).ravel()
    zt = solve_ivp(rhs, (0.0, dt), z0, method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1].reshape(n, n + m)
    np.testing.assert_allclose(phi, zt[:, :n], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(gamma, zt[:, n:], rtol=1e-8, atol=1e-10)


def test_hover_discretisation_is_the_exact_polynomial():
    """The hover A is nilpotent (A^4 = 0), so Phi and Gamma are finite Taylor sums."""
    model = quadrotor_hover_model(MASS, INERTIA, G)
    a, b, t = model.A, model.B, 0.25
    assert np.all(np.linalg.matrix_power(a, 4) == 0)
    phi_exact = sum(np.linalg.matrix_power(a, k) * t**k / factorial(k) for k in range(4))
    gamma_exact = sum(np.linalg.matrix_power(a, k) @ b * t ** (k + 1) / factorial(k + 1) for k in range(4))
    phi, gamma = discretise(model, t)
    np.testing.assert_allclose(phi, phi_exact, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(gamma, gamma_exact, rtol=1e-13, atol=1e-15)
    # A roll torque reaches py through p -> phi -> vy = -g phi -> py: -g t^4 / (24 Jxx).
    assert gamma[1, 1] == pytest.approx(-G * t**4 / (24 * INERTIA[0, 0]), rel=1e-13)


@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("t", [0.0, 0.1, 0.25, 2.0])
def test_input_gain_matches_adaptive_quadrature(name, t):
    model = MODELS[name]()
    ref, err = quad_vec(lambda s: expm(model.A * s) @ model.B, 0.0, t, epsabs=1e-13, epsrel=1e-12)
    gain = model.input_gain(t)
    assert gain.shape == (model.n, model.m)
    np.testing.assert_allclose(gain, ref, rtol=1e-10, atol=1e-12 + 10 * err)


def test_transition_and_gain_broadcast_over_times():
    model = random_stable_model(3)
    ts = np.array([[0.0, 0.3, 0.6], [1.0, 1.5, 2.0]])
    phis, gains = model.transition(ts), model.input_gain(ts)
    assert phis.shape == (2, 3, model.n, model.n) and gains.shape == (2, 3, model.n, model.m)
    for idx in np.ndindex(ts.shape):
        np.testing.assert_allclose(phis[idx], expm(model.A * ts[idx]), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(phis[0, 0], np.eye(model.n), atol=0)
    np.testing.assert_allclose(gains[0, 0], 0.0, atol=0)
    # Semigroup: G(t + s) = G(t) + Phi(t) G(s).
    np.testing.assert_allclose(gains[1, 0], gains[0, 2] + phis[0, 2] @ model.input_gain(0.4), rtol=1e-12, atol=1e-14)


def test_hover_model_entries_are_math_md_section_1():
    model = quadrotor_hover_model(MASS, INERTIA, G)
    assert model.state_names == HOVER_STATES and model.input_names == HOVER_INPUTS
    a = np.zeros((10, 10))
    a[0, 3] = a[1, 4] = a[2, 5] = 1.0
    a[3, 7], a[4, 6] = G, -G
    a[6, 8] = a[7, 9] = 1.0
    b = np.zeros((10, 3))
    b[5, 0], b[8, 1], b[9, 2] = 1 / MASS, 1 / INERTIA[0, 0], 1 / INERTIA[1, 1]
    np.testing.assert_array_equal(model.A, a)
    np.testing.assert_allclose(model.B, b, rtol=1e-15)
    np.testing.assert_array_equal(model.C, np.eye(10)[:3])
    vehicle_model = Vehicle(MASS, INERTIA, G).hover_model()
    np.testing.assert_array_equal(vehicle_model.A, model.A)
    np.testing.assert_array_equal(vehicle_model.B, model.B)
    np.testing.assert_allclose(quadrotor_hover_model(MASS, np.diag(INERTIA), G).B, b, rtol=1e-15)


def test_vehicle_from_dict():
    v = Vehicle.from_dict({"mass": 0.5, "inertia": [2.3e-3, 2.3e-3, 4.0e-3]})
    assert v.mass == 0.5 and v.g == 9.81 and v.hover_thrust == pytest.approx(0.5 * 9.81)
    np.testing.assert_array_equal(v.inertia, INERTIA)
    full = np.array([[1.0, 0.1, 0.0], [0.1, 2.0, 0.0], [0.0, 0.0, 3.0]])
    v2 = Vehicle.from_dict({"mass": 1, "inertia": full.tolist(), "g": 9.8, "name": "x500"})
    np.testing.assert_array_equal(v2.inertia, full)
    assert v2.g == 9.8 and v2.name == "x500"


@pytest.mark.parametrize("data, missing", [
    ({"inertia": [1.0, 1.0, 1.0]}, "mass"),
    ({"mass": 0.5}, "inertia"),
    ({"mass": 0.5, "g": 9.81}, "inertia"),
])
def test_vehicle_from_dict_names_the_missing_key(data, missing):
    with pytest.raises(InvalidInput, match=f"missing key '{missing}'"):
        Vehicle.from_dict(data)


@pytest.mark.parametrize("kwargs, match", [
    ({"mass": 0.0, "inertia": INERTIA}, "mass"),
    ({"mass": -1.0, "inertia": INERTIA}, "mass"),
    ({"mass": np.nan, "inertia": INERTIA}, "mass"),
    ({"mass": 0.5, "inertia": np.diag([1.0, 0.0, 1.0])}, "inertia.*positive definite"),
    ({"mass": 0.5, "inertia": np.diag([1.0, -1.0, 1.0])}, "inertia.*positive semidefinite"),
    ({"mass": 0.5, "inertia": np.eye(2)}, "inertia.*shape"),
    ({"mass": 0.5, "inertia": INERTIA, "g": 0.0}, "g"),
])
def test_vehicle_rejects_bad_parameters(kwargs, match):
    with pytest.raises(InvalidInput, match=match):
        Vehicle(**kwargs)


@pytest.mark.parametrize("a, b, kwargs, match", [
    (np.zeros((2, 3)), np.zeros((2, 1)), {}, "A: expected a square matrix"),
    (np.zeros(3), np.zeros((3, 1)), {}, "A: expected a 2-D matrix"),
    (np.eye(3), np.zeros((2, 1)), {}, r"B: expected shape \(3, None\)"),
    (np.eye(3), np.zeros(3), {}, "B: expected a 2-D matrix"),
    (np.diag([1.0, np.nan, 1.0]), np.zeros((3, 1)), {}, "A: expected finite"),
    (np.eye(3), np.full((3, 1), np.inf), {}, "B: expected finite"),
    (np.eye(3), np.zeros((3, 1)), {"state_names": ("a", "b")}, "names"),
    (np.eye(3), np.zeros((3, 1)), {"input_names": ("u", "v")}, "names"),
    (np.eye(3), np.zeros((3, 1)), {"position": (0, 3)}, "position"),
    ([["a"]], np.zeros((1, 1)), {}, "A: expected a matrix of numbers"),
])
def test_linear_model_rejects_bad_shapes(a, b, kwargs, match):
    with pytest.raises(InvalidInput, match=match):
        LinearModel(a, b, **kwargs)


@pytest.mark.parametrize("dt", [0.0, -0.1, np.inf, np.nan, "x"])
def test_discretise_rejects_bad_step(dt):
    with pytest.raises(InvalidInput, match="dt"):
        discretise(constant_velocity_model(3), dt)


def test_models_are_immutable():
    model = quadrotor_hover_model(MASS, INERTIA, G)
    with pytest.raises(ValueError):
        model.A[0, 0] = 1.0
    with pytest.raises(AttributeError):
        model.name = "other"
