"""Input levels (core.levels, core.airframe, core.validity) against computations that do not use them.

- the linear models against finite differences of the simulated vehicle (core.airframe: rigid body,
  drag, the flight controller), at hover and at the trim of 5 m/s;
- the inner loop's time constant and gain against the simulated step response;
- every level's support function against brute-force simulated trajectories (test_reach's);
- a scenario turned by a yaw designs the same sets, its tubes turned;
- the validity guard on the paper's head-on with the torque bound x10 and x100;
- the paper's torque level unchanged.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml

from reach_ca.core.dynamics import airframe
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.scenarios.encounter import design
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.dynamics.levels import control_bound, heading_rotation, level_model, level_state, trim
from reach_ca.core.dynamics.models import Vehicle, quadrotor_hover_model
from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, integrate, rotation_from_euler_zyx
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.scenarios.scenario import load_scenario, scenario_from_dict
from reach_ca.core.design.validity import ModelInvalid, Validity, measure_model_error

from test_reach import simulate, unit

CONFIG = Path(__file__).resolve().parents[1] / "config"
VEHICLE_FILE = CONFIG / "vehicles" / "small_quad.yaml"


def vehicle(level="attitude", order=1):
    data = yaml.safe_load(VEHICLE_FILE.read_text())
    data["input_level"] = level
    data["inner_loop"]["order"] = order
    return Vehicle.from_dict(data)


def body_state(v: Vehicle, p, vel, phi, theta, rates=(0.0, 0.0, 0.0), thrust=None):
    rot = rotation_from_euler_zyx(phi, theta, 0.0)
    t = v.hover_thrust if thrust is None else thrust
    return np.concatenate([p, vel, rot.reshape(9), rates, [t]])


def reduced_derivative(v: Vehicle, z, u, with_rates: bool):
    """d/dt of (p, v, phi, theta[, phi', theta']) of the simulated vehicle (controller included),
    with the actual thrust at the commanded one (the motor lag's steady state)."""
    rates = (z[8], z[9], 0.0) if with_rates else (0.0, 0.0, 0.0)
    x = body_state(v, z[0:3], z[3:6], z[6], z[7], rates, v.hover_thrust + u[0])
    thrust, torque = airframe.controller_inputs(v, x, u)
    x[airframe.STATE_DIM] = thrust
    d = airframe._derivative(x, thrust, torque, v, np.linalg.inv(v.inertia), np.zeros(3), v.controller.thrust_tau)
    rot, rdot = x[6:15].reshape(3, 3), d[6:15].reshape(3, 3)
    h = 1e-7
    ang = (euler_zyx_from_rotation(rot + h * rdot) - euler_zyx_from_rotation(rot - h * rdot)) / (2 * h)
    out = np.concatenate([d[0:6], ang[0:2]])
    if with_rates:
        out = np.concatenate([out, d[15:17]])
    return out


def jacobians(v: Vehicle, z0, u0, with_rates: bool):
    n = len(z0)
    eps = 1e-6
    a = np.column_stack([(reduced_derivative(v, z0 + eps * e, u0, with_rates)
                          - reduced_derivative(v, z0 - eps * e, u0, with_rates)) / (2 * eps) for e in np.eye(n)])
    b = np.column_stack([(reduced_derivative(v, z0, u0 + eps * e, with_rates)
                          - reduced_derivative(v, z0, u0 - eps * e, with_rates)) / (2 * eps) for e in np.eye(3)])
    return a, b, reduced_derivative(v, z0, u0, with_rates)


def test_second_order_attitude_model_is_the_linearised_simulated_vehicle_at_hover():
    """The cascaded attitude P / rate P loop is exactly second order for small angles: every entry
    of A and B (the constant state aside) equals the simulated vehicle's finite differences."""
    v = vehicle(order=2)
    model = level_model(v)
    a_fd, b_fd, f0 = jacobians(v, np.zeros(10), np.zeros(3), with_rates=True)
    np.testing.assert_allclose(f0, 0.0, atol=1e-9)                     # hover is an equilibrium
    np.testing.assert_allclose(a_fd, model.A[:10, :10], atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(b_fd, model.B[:10], atol=1e-5, rtol=1e-6)
    np.testing.assert_allclose(model.A[:10, 10], 0.0)                   # no trim offset at hover


@pytest.mark.parametrize("speed", [0.0, 5.0, 8.0])
def test_attitude_model_velocity_rows_are_the_vehicles_at_the_trim(speed):
    """Linearised about the trim that holds `speed` against drag (not about hover): the velocity
    rows (drag, tilt coupling, thrust direction) and the trim's constant part agree with finite
    differences of the simulated vehicle there."""
    v = vehicle()
    model = level_model(v, (speed, 0.0, 0.0))
    tr = trim(v, (speed, 0.0, 0.0))
    k = np.asarray(v.inner_loop.gain)
    z0 = np.array([0, 0, 0, speed, 0, 0, tr.phi, tr.theta], dtype=float)
    u0 = np.array([tr.thrust - v.hover_thrust, tr.phi / k[0], tr.theta / k[1]])
    a_fd, b_fd, f0 = jacobians(v, z0, u0, with_rates=False)
    np.testing.assert_allclose(f0[3:6], 0.0, atol=1e-9)                 # the trim holds the speed
    np.testing.assert_allclose(a_fd[3:6], model.A[3:6, :8], atol=1e-6)
    np.testing.assert_allclose(b_fd[3:6], model.B[3:6], atol=1e-6)
    # The affine model at the trim point has zero derivative too (the `one` state carries it).
    x = np.concatenate([z0, [1.0]])
    np.testing.assert_allclose((model.A @ x + model.B @ u0)[3:6], 0.0, atol=1e-9)
    if speed > 0:
        assert tr.theta > 0.1                                            # drag needs real tilt


def test_acceleration_model_is_the_linearised_simulated_vehicle():
    """v' = a - D v exactly; a = (T/m) R e3 - g e3 of the simulated vehicle."""
    v = vehicle("acceleration")
    model = level_model(v)
    x = airframe.initial_state(v, np.zeros(3), np.array([4.0, -1.0, 0.5]))
    d = airframe._derivative(x, x[airframe.STATE_DIM], np.zeros(3), v, np.linalg.inv(v.inertia), np.zeros(3), 0.0)
    a = airframe.thrust_acceleration(v, x)
    state = np.concatenate([x[0:6], a])
    np.testing.assert_allclose(d[3:6], (model.A @ state)[3:6], atol=1e-12)


def step_response(v: Vehicle, command, signal, dt=0.001, duration=1.5):
    x = airframe.initial_state(v, np.zeros(3), np.zeros(3))
    out = []
    for _ in range(int(round(duration / dt))):
        x = airframe.step(v, x, command, dt, substeps=1)
        out.append(signal(x))
    return np.arange(1, len(out) + 1) * dt, np.array(out)


@pytest.mark.parametrize("axis", [0, 1])
def test_attitude_step_response_matches_the_models_time_constant_and_gain(axis):
    v = vehicle()
    cmd = np.zeros(3)
    cmd[1 + axis] = 0.1
    t, angle = step_response(v, cmd, lambda x: euler_zyx_from_rotation(x[6:15].reshape(3, 3))[axis])
    gain = angle[-1] / 0.1
    t63 = t[np.argmax(angle >= 0.632 * angle[-1])]
    assert gain == pytest.approx(v.inner_loop.gain[axis], rel=0.10)
    assert t63 == pytest.approx(v.inner_loop.tau[axis], rel=0.10)


@pytest.mark.parametrize("axis", [0, 2])
def test_acceleration_step_response_matches_the_models_time_constants(axis):
    v = vehicle("acceleration")
    cmd = np.zeros(3)
    cmd[axis] = 1.0
    t, acc = step_response(v, cmd, lambda x: airframe.thrust_acceleration(v, x)[axis])
    t63 = t[np.argmax(acc >= 0.632 * acc[-1])]
    assert acc[-1] == pytest.approx(1.0, rel=0.02)
    assert t63 == pytest.approx(v.inner_loop.accel_tau[axis], rel=0.10)


def level_case(level):
    """A level model with an initial set and control tube of realistic size (attitude: at the
    trim of 5 m/s, the constant state exactly 1)."""
    v = vehicle(level, order=2 if level == "attitude" else 1)
    vel = (5.0, 0.0, 0.0)
    model = level_model(v, vel)
    semi = [3.0, 0.2, 0.2] if level == "attitude" else [2.0, 2.0, 1.0]
    ubar = control_bound(v, [0.0, 0.0, 0.0], semi, vel)
    x10 = np.concatenate([[1.0, -2.0, 20.0], vel, [0.0, trim(v, vel).theta] if level == "attitude" else [0, 0],
                          [0.0, 0.0]])
    x, cov = level_state(v, model, x10, np.diag([0.3] * 3 + [0.1] * 3 + [0.02] * 2 + [0.02] * 2) ** 2)
    rng = np.random.default_rng(3)
    steps = 8
    z = unit(rng, steps, 3) * rng.uniform(0, 0.6, size=(steps, 1))
    alpha = rng.uniform(0.0, 1.0, steps)
    lm = np.linalg.cholesky(ubar.shape)
    return model, Ellipsoid(x, 16.0 * cov), ControlTube(0.25, ubar.center + z @ lm.T, alpha, ubar.shape)


@pytest.mark.parametrize("level", ["torque", "attitude", "acceleration"])
@pytest.mark.parametrize("t", [0.37, 1.0, 2.0])
def test_each_levels_support_function_bounds_and_is_attained_by_trajectories(level, t):
    if level == "torque":
        model = quadrotor_hover_model(0.5, np.diag([2.3e-3, 2.3e-3, 4.0e-3]))
        initial = Ellipsoid(np.zeros(10), np.diag([0.05] * 3 + [0.01] * 3 + [1e-3] * 2 + [1e-4] * 2) ** 2)
        controls = ControlTube.constant(Ellipsoid(np.zeros(3), np.diag([0.1, 3e-5, 3e-5]) ** 2), 0.25, 8)
    else:
        model, initial, controls = level_case(level)
    tube = ReachTube(model, initial, controls)
    ls = unit(np.random.default_rng(int(t * 100)), 6, 3) @ model.C
    sampled = simulate(model, initial, controls, t, ls) @ ls.T
    support = tube.support(ls, t)
    width = support - ls @ tube.center(t)
    assert np.all(width > 0)
    assert np.all(sampled.max(axis=0) <= support + 1e-9 * width + 1e-12)
    own = sampled[np.arange(len(ls)), np.arange(len(ls))]
    assert np.all(support - own <= 1e-5 * width + 1e-12)


def turned_by(data: dict, degrees: float) -> dict:
    """The scenario mapping with the whole encounter turned about the world z axis."""
    rot = heading_rotation(np.radians(degrees))
    out = yaml.safe_load(yaml.safe_dump(data))
    ego = out["ego"]
    for key in ("position", "velocity", "goal"):
        ego[key] = (rot @ np.asarray(ego[key], dtype=float)).tolist()
    ego["heading_deg"] = float(ego.get("heading_deg", 0.0)) + degrees
    for it in out["intruders"]:
        for key in ("position", "velocity"):
            it[key] = (rot @ np.asarray(it[key], dtype=float)).tolist()
    return out


@pytest.mark.parametrize("degrees", [60.0, -135.0])
def test_a_scenario_turned_by_a_yaw_designs_the_same_sets_with_its_tubes_turned(degrees):
    path = CONFIG / "scenarios" / "realistic_head_on.yaml"
    data = yaml.safe_load(path.read_text())
    straight = scenario_from_dict(data, path.parent)
    turned = scenario_from_dict(turned_by(data, degrees), path.parent)
    assert turned.yaw == pytest.approx(np.radians(degrees))
    a = design(straight, nonlinear_samples=0, validity=False)
    b = design(turned, nonlinear_samples=0, validity=False)
    np.testing.assert_allclose(b.q, a.q, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(b.alpha, a.alpha, rtol=1e-7, atol=1e-9)
    assert b.verified_margin == pytest.approx(a.verified_margin, abs=1e-7)
    # In the world, b's tube is a's turned by the angle the whole encounter was turned.
    rot = heading_rotation(np.radians(degrees))
    for t in (0.0, 2.5, 5.0):
        ca = rot @ heading_rotation(straight.yaw) @ a.ego_tube.center(t)[:3]
        cb = heading_rotation(turned.yaw) @ b.ego_tube.center(t)[:3]
        np.testing.assert_allclose(cb, ca, atol=1e-6)


def test_the_shipped_yawed_scenario_is_the_head_on_turned_by_60_degrees():
    data = yaml.safe_load((CONFIG / "scenarios" / "realistic_head_on.yaml").read_text())
    shipped = yaml.safe_load((CONFIG / "scenarios" / "realistic_yawed.yaml").read_text())
    turned = turned_by(data, 60.0)
    assert shipped["ego"]["heading_deg"] == 60.0
    np.testing.assert_allclose(shipped["ego"]["position"], turned["ego"]["position"], atol=1e-4)
    np.testing.assert_allclose(shipped["intruders"][0]["position"], turned["intruders"][0]["position"], atol=1e-4)
    np.testing.assert_allclose(shipped["intruders"][0]["velocity"], turned["intruders"][0]["velocity"], atol=1e-4)


@pytest.mark.parametrize("factor", [10, 100])
def test_validity_guard_refuses_head_on_with_the_torque_bound_raised(factor):
    """The paper's head-on with the torque semi-axes x10 and x100: the linear tubes may be clear,
    but the nonlinear vehicle leaves them by metres, so the design is never called safe."""
    data = yaml.safe_load((CONFIG / "scenarios" / "head_on.yaml").read_text())
    data["control_bound"]["semi_axes"] = [0.1, 6.0e-5 * factor, 6.0e-5 * factor]
    scenario = scenario_from_dict(data, CONFIG / "scenarios")
    report = design(scenario, nonlinear_samples=16)
    assert report.status != "safe"
    assert report.model_error.value > 5.0
    assert "model error" in report.status_reason
    with pytest.raises(ModelInvalid, match="model error"):
        report.model_error.require()


def test_validity_guard_passes_the_papers_head_on_unchanged():
    report = design(load_scenario(CONFIG / "scenarios" / "head_on.yaml"))
    assert report.status == "safe"
    assert report.model_error.value < 1e-3
    assert report.design_separation == report.scenario.settings.separation   # nothing inflated


def test_model_error_grows_with_wind_the_model_does_not_know():
    """Open loop (no disturbance bound, so no feedback) a 3 m/s wind costs metres; the shipped
    bound's ancillary feedback holds the same wind to a fraction of a metre."""
    from dataclasses import replace

    from reach_ca.core.dynamics.disturbance import Disturbance

    v = replace(vehicle(), disturbance=Disturbance.none())
    calm = measure_model_error(v, [0, 0, 0], [3.0, 0.2, 0.2], 0.2, 25, Validity(speeds=(5.0,), samples=8))
    windy = measure_model_error(v, [0, 0, 0], [3.0, 0.2, 0.2], 0.2, 25,
                                Validity(speeds=(5.0,), samples=8, wind=(3.0, 0.0, 0.0)))
    assert windy.value > calm.value + 1.0
    held = measure_model_error(vehicle(), [0, 0, 0], [3.0, 0.2, 0.2], 0.2, 25,
                               Validity(speeds=(5.0,), samples=8, wind=(3.0, 0.0, 0.0)))
    assert held.value < windy.value / 3


def test_attitude_bound_beyond_the_tilt_limit_is_refused_with_the_numbers():
    v = vehicle()
    with pytest.raises(InvalidInput, match=r"max_tilt 35.0 deg"):
        control_bound(v, [0, 0, 0], [3.0, 0.4, 0.4], (8.0, 0.0, 0.0))


def test_torque_level_is_the_papers_model_and_its_airframe_the_open_loop_rigid_body():
    v = Vehicle(0.5, np.diag([2.3e-3, 2.3e-3, 4.0e-3]))
    assert v.input_level == "torque"
    paper = quadrotor_hover_model(0.5, np.diag([2.3e-3, 2.3e-3, 4.0e-3]))
    np.testing.assert_array_equal(level_model(v).A, paper.A)
    np.testing.assert_array_equal(level_model(v).B, paper.B)
    x = airframe.initial_state(v, [1.0, 2.0, 3.0], [0.2, -0.1, 0.0])
    u = np.array([0.05, 3e-5, -2e-5])
    stepped = airframe.step(v, x, u, 0.01, substeps=2)
    reference = integrate(x[:18], v.hover_thrust + u[0], np.array([u[1], u[2], 0.0]), 0.01, v, substeps=2)
    np.testing.assert_allclose(stepped[:18], reference, rtol=0, atol=1e-15)


def test_a_design_frame_tube_seen_in_the_world_is_the_same_set_rotated():
    from reach_ca.core.dynamics.levels import world_tube

    model, initial, controls = level_case("attitude")
    tube = ReachTube(model, initial, controls)
    psi = 1.1
    seen = world_tube(tube, psi)
    ls = unit(np.random.default_rng(5), 8, 3)
    rot = heading_rotation(psi)
    for t in (0.3, 1.7):
        np.testing.assert_allclose(seen.support(ls @ seen.model.C, t), tube.support((ls @ rot) @ model.C, t),
                                   rtol=1e-10, atol=1e-10)
    assert world_tube(tube, 0.0) is tube
