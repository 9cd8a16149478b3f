"""The nonlinear quadrotor (paper Eq. 8) against its linearisation, physics and scipy's rotations.

Reference quantities are built here from first principles (elementary rotations, Euler-angle
formulas, scipy.spatial.transform, scipy.integrate) rather than from the module under test.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.models import Vehicle, discretise, quadrotor_hover_model
from reach_ca.core.dynamics.quadrotor import (
    QuadrotorState,
    derivative,
    euler_zyx_from_rotation,
    from_hover_coordinates,
    hover_inputs,
    integrate,
    quat_to_rotation,
    rotation_from_euler_zyx,
    rotation_to_quat,
    step,
    to_hover_coordinates,
)

MASS = 0.5
INERTIA = np.diag([2.3e-3, 2.3e-3, 4.0e-3])
G = 9.81


@pytest.fixture
def vehicle():
    return Vehicle(MASS, INERTIA, G)


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def embed(x10, yaw=0.0, r=0.0):
    """Hover coordinates -> 18-vector, with R = Rz(yaw) Ry(theta) Rx(phi) from elementary rotations."""
    rot = rz(yaw) @ ry(x10[7]) @ rx(x10[6])
    return np.concatenate([x10[0:6], rot.reshape(9), [x10[8], x10[9], r]])


def hover_rates(x18, f18):
    """d/dt of (p, v, phi, theta, p, q) along f18, from phi = atan2(R21, R22), theta = -asin(R20)."""
    rot, rdot = x18[6:15].reshape(3, 3), f18[6:15].reshape(3, 3)
    phid = (rot[2, 2] * rdot[2, 1] - rot[2, 1] * rdot[2, 2]) / (rot[2, 1] ** 2 + rot[2, 2] ** 2)
    thetad = -rdot[2, 0] / np.sqrt(1.0 - rot[2, 0] ** 2)
    return np.concatenate([f18[0:6], [phid, thetad], f18[15:17]])


def rates10(x10, u3, veh):
    """The nonlinear model's rates in hover coordinates, yaw and r held at 0, inputs (dF, tau_x, tau_y)."""
    x18 = embed(x10)
    f18 = derivative(x18, MASS * G + u3[0], np.array([u3[1], u3[2], 0.0]), veh)
    return hover_rates(x18, f18)


# (a) linearisation -----------------------------------------------------------------------------

def central_jacobian(fun, x0, eps):
    cols = []
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = eps
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * eps))
    return np.stack(cols, axis=1)


def test_jacobian_at_hover_is_the_hover_model(vehicle):
    x0, u0 = np.zeros(10), np.zeros(3)
    a_fd = central_jacobian(lambda x: rates10(x, u0, vehicle), x0, 1e-6)
    b_fd = central_jacobian(lambda u: rates10(x0, u, vehicle), u0, 1e-6)
    lin = quadrotor_hover_model(MASS, INERTIA, G)
    np.testing.assert_allclose(a_fd, lin.A, rtol=1e-6, atol=1e-6 * np.abs(lin.A).max())
    np.testing.assert_allclose(b_fd, lin.B, rtol=1e-6, atol=1e-6 * np.abs(lin.B).max())
    # The signs of docs/math.md section 1, spelled out: vx' = g theta, vy' = -g phi.
    assert a_fd[3, 7] == pytest.approx(G, rel=1e-6) and a_fd[4, 6] == pytest.approx(-G, rel=1e-6)


def test_jacobian_with_unequal_inertia(vehicle):
    veh = Vehicle(1.3, np.diag([0.01, 0.02, 0.03]), G)
    x0, u0 = np.zeros(10), np.zeros(3)

    def rates(x10, u3):
        x18 = embed(x10)
        return hover_rates(x18, derivative(x18, 1.3 * G + u3[0], np.array([u3[1], u3[2], 0.0]), veh))

    lin = quadrotor_hover_model(1.3, veh.inertia, G)
    np.testing.assert_allclose(central_jacobian(lambda x: rates(x, u0), x0, 1e-6), lin.A, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(central_jacobian(lambda u: rates(x0, u), u0, 1e-6), lin.B, rtol=1e-6, atol=1e-4)


def test_hover_inputs_map(vehicle):
    thrust, torque = hover_inputs([0.2, 1e-3, -2e-3], vehicle)
    assert thrust == pytest.approx(MASS * G + 0.2, rel=1e-15)
    np.testing.assert_array_equal(torque, [1e-3, -2e-3, 0.0])
    thrusts, torques = hover_inputs(np.zeros((4, 3)), vehicle)
    assert thrusts.shape == (4,) and torques.shape == (4, 3)


# (b) hover equilibrium -------------------------------------------------------------------------

@pytest.mark.parametrize("velocity", [(0.0, 0.0, 0.0), (1.5, -0.5, 0.25)])
def test_hover_is_an_equilibrium(vehicle, velocity):
    s0 = QuadrotorState.hover([1.0, -2.0, 3.0], velocity)
    s = s0
    for _ in range(20):
        s = step(s, vehicle.hover_thrust, np.zeros(3), 0.25, vehicle)
    np.testing.assert_allclose(s.position, s0.position + 5.0 * np.asarray(velocity), atol=1e-12)
    np.testing.assert_allclose(s.velocity, velocity, atol=1e-12)
    np.testing.assert_allclose(s.rotation, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(s.omega, 0.0, atol=1e-14)


def test_tilted_constant_thrust_is_uniform_acceleration(vehicle):
    """Omega = 0 and no torque keep R fixed, so v' = -g e3 + (F/m) R e3 is constant."""
    rot = Rotation.from_euler("ZYX", [0.4, -0.3, 0.2]).as_matrix()
    p0, v0, thrust, t = np.array([0.0, 1.0, 2.0]), np.array([0.3, 0.0, -0.1]), 6.0, 2.0
    s = QuadrotorState(p0, v0, rot, np.zeros(3))
    for _ in range(8):
        s = step(s, thrust, np.zeros(3), t / 8, vehicle)
    acc = -G * np.array([0, 0, 1.0]) + thrust / MASS * rot[:, 2]
    np.testing.assert_allclose(s.velocity, v0 + acc * t, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s.position, p0 + v0 * t + 0.5 * acc * t**2, rtol=1e-12, atol=1e-11)


# (c) long tumbling integration -----------------------------------------------------------------

def test_tumbling_keeps_rotation_and_conserves_momentum():
    """Torque-free: the world-frame angular momentum R J Omega and the energy Omega'J Omega/2 are
    invariants of Euler's equations; R must stay in SO(3)."""
    j = np.array([[2.3e-3, 2e-4, -1e-4], [2e-4, 3.1e-3, 3e-4], [-1e-4, 3e-4, 4.0e-3]])  # products of inertia
    veh = Vehicle(MASS, j, G)
    rng = np.random.default_rng(3)
    rots = Rotation.random(5, random_state=7).as_matrix()
    omegas = rng.normal(scale=8.0, size=(5, 3))
    x = np.concatenate([np.zeros((5, 6)), rots.reshape(5, 9), omegas], axis=1)
    mom0 = np.einsum("kij,jl,kl->ki", rots, j, omegas)
    energy0 = 0.5 * np.einsum("ki,ij,kj->k", omegas, j, omegas)
    for _ in range(2000):  # 20 s at 10 ms, rates up to ~ 15 rad/s: hundreds of turns
        x = integrate(x, 0.0, np.zeros(3), 0.01, veh, substeps=2)
    rot, om = x[:, 6:15].reshape(5, 3, 3), x[:, 15:18]
    np.testing.assert_allclose(np.swapaxes(rot, 1, 2) @ rot, np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("kij,jl,kl->ki", rot, j, om), mom0, rtol=1e-6, atol=1e-6 * np.abs(mom0).max())
    np.testing.assert_allclose(0.5 * np.einsum("ki,ij,kj->k", om, j, om), energy0, rtol=1e-6)


def test_step_matches_adaptive_integration(vehicle):
    """RK4 + projection against scipy's DOP853 on the same vector field, over a tumbling manoeuvre."""
    s0 = QuadrotorState([0.0, 0.0, 1.0], [0.5, -0.2, 0.1], Rotation.from_euler("ZYX", [0.3, 0.2, -0.1]).as_matrix(),
                        [2.0, -1.0, 0.5])
    thrust, torque = 5.5, np.array([2e-3, -1e-3, 5e-4])
    ref = solve_ivp(lambda t, x: derivative(x, thrust, torque, vehicle), (0, 1.0), s0.as_vector(),
                    method="DOP853", rtol=1e-12, atol=1e-12).y[:, -1]
    s = s0
    for _ in range(100):
        s = step(s, thrust, torque, 0.01, vehicle)
    np.testing.assert_allclose(s.as_vector(), ref, atol=1e-8)


# (d) agreement with the ZOH-discretised linear model -------------------------------------------

def linear_vs_nonlinear_error(amplitude, veh, dt=0.25, steps=8):
    lin = quadrotor_hover_model(MASS, INERTIA, G)
    phi, gamma = discretise(lin, dt)
    rng = np.random.default_rng(11)
    shape = rng.uniform(-1, 1, size=(steps, 3)) * np.array([0.02, 1e-4, 1e-4])  # N, N m, N m: ~0.1 rad tilts
    us = amplitude * shape
    x_lin, x = np.zeros(10), embed(np.zeros(10))
    for u in us:
        x_lin = phi @ x_lin + gamma @ u
        x = integrate(x, MASS * G + u[0], np.array([u[1], u[2], 0.0]), dt, veh, substeps=8)
    x_non = np.concatenate([x[0:6], Rotation.from_matrix(x[6:15].reshape(3, 3)).as_euler("ZYX")[[2, 1]], x[15:17]])
    return np.linalg.norm(x_non - x_lin), np.linalg.norm(x_lin)


def test_small_inputs_agree_with_linear_model_to_second_order(vehicle):
    errs, sizes = zip(*(linear_vs_nonlinear_error(a, vehicle) for a in (1.0, 0.5, 0.25)))
    assert sizes[0] > 0.1  # the manoeuvre is not trivial: the linear state moves
    assert errs[0] < 0.05 * sizes[0]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.7) & (ratios < 4.3)), ratios


# (e) rotations and coordinates -----------------------------------------------------------------

def unit_quats():
    return arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(
        lambda q: np.linalg.norm(q) > 1e-3).map(lambda q: q / np.linalg.norm(q))


@settings(max_examples=200, deadline=None)
@given(unit_quats())
def test_quaternion_round_trips(q):
    rot = quat_to_rotation(q)
    scipy_rot = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy is (x, y, z, w)
    np.testing.assert_allclose(rot, scipy_rot, atol=1e-12)
    np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
    back = rotation_to_quat(rot)
    assert back[0] >= 0
    assert min(np.linalg.norm(back - q), np.linalg.norm(back + q)) < 1e-10  # q and -q are one rotation
    np.testing.assert_allclose(quat_to_rotation(back), rot, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(unit_quats())
def test_euler_zyx_round_trip(q):
    rot = quat_to_rotation(q)
    roll, pitch, yaw = euler_zyx_from_rotation(rot)
    np.testing.assert_allclose(rz(yaw) @ ry(pitch) @ rx(roll), rot, atol=1e-9)
    np.testing.assert_allclose(rotation_from_euler_zyx(roll, pitch, yaw), rot, atol=1e-9)
    if abs(pitch) < 1.5:  # away from gimbal lock the angles are unique: compare with scipy
        diff = np.array([yaw, pitch, roll]) - Rotation.from_matrix(rot).as_euler("ZYX")
        np.testing.assert_allclose(np.angle(np.exp(1j * diff)), 0.0, atol=1e-9)  # modulo 2 pi


def test_rotation_helpers_vectorise():
    rots = Rotation.random(6, random_state=1)
    quats = rotation_to_quat(rots.as_matrix())
    np.testing.assert_allclose(quat_to_rotation(quats), rots.as_matrix(), atol=1e-12)
    q_scipy = rots.as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(quats, q_scipy * np.sign(q_scipy[:, :1]), atol=1e-12)
    np.testing.assert_allclose(quat_to_rotation(2.5 * quats), rots.as_matrix(), atol=1e-12)  # normalised


def test_hover_coordinates_round_trip():
    x10 = np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3, 0.15, -0.25, 0.4, -0.5])
    s = from_hover_coordinates(x10, yaw=0.7, r=0.3)
    np.testing.assert_allclose(s.rotation, rz(0.7) @ ry(-0.25) @ rx(0.15), atol=1e-14)
    np.testing.assert_allclose(s.omega, [0.4, -0.5, 0.3])
    np.testing.assert_allclose(to_hover_coordinates(s), x10, atol=1e-13)
    np.testing.assert_allclose(to_hover_coordinates(np.stack([s.as_vector()] * 3)), np.tile(x10, (3, 1)), atol=1e-13)
    s2 = QuadrotorState.from_vector(s.as_vector())
    np.testing.assert_array_equal(s2.as_vector(), s.as_vector())
    np.testing.assert_array_equal(s.as_vector()[6:15], s.rotation.reshape(9))  # R row-major


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: quat_to_rotation([1.0, np.nan, 0.0, 0.0]), "finite"),
        (lambda: quat_to_rotation([0.0, 0.0, 0.0, 0.0]), "non-zero"),
        (lambda: quat_to_rotation([1.0, 0.0, 0.0]), r"\(\.\.\., 4\)"),
        (lambda: rotation_to_quat(np.full((3, 3), np.inf)), "finite"),
        (lambda: rotation_to_quat(np.diag([1.0, 1.0, -1.0])), "rotation matrix"),
        (lambda: rotation_to_quat(2 * np.eye(3)), "rotation matrix"),
        (lambda: euler_zyx_from_rotation(np.eye(2)), "3x3"),
        (lambda: QuadrotorState([0, 0, np.inf], [0, 0, 0], np.eye(3), [0, 0, 0]), "position.*finite"),
        (lambda: QuadrotorState([0, 0, 0], [0, 0, 0], np.ones((3, 3)), [0, 0, 0]), "rotation matrix"),
        (lambda: QuadrotorState([0, 0], [0, 0, 0], np.eye(3), [0, 0, 0]), "position"),
        (lambda: QuadrotorState.from_vector(np.zeros(12)), "18"),
        (lambda: from_hover_coordinates(np.zeros(9)), "hover coordinates"),
        (lambda: hover_inputs([np.nan, 0.0, 0.0], Vehicle(MASS, INERTIA)), "finite"),
    ],
)
def test_invalid_input_is_rejected(call, match):
    with pytest.raises(InvalidInput, match=match):
        call()


def test_invalid_dynamics_arguments(vehicle):
    x = QuadrotorState.hover([0, 0, 0]).as_vector()
    with pytest.raises(InvalidInput, match="thrust.*finite"):
        derivative(x, np.nan, np.zeros(3), vehicle)
    with pytest.raises(InvalidInput, match="torque"):
        derivative(x, 1.0, np.zeros(2), vehicle)
    with pytest.raises(InvalidInput, match="dt"):
        integrate(x, 1.0, np.zeros(3), 0.0, vehicle)
    with pytest.raises(InvalidInput, match="substeps"):
        integrate(x, 1.0, np.zeros(3), 0.1, vehicle, substeps=0)
