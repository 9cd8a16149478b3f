"""Identification from flight logs: the fits recover known parameters, the refusals say why and
write nothing, the readers agree with what was written, and model-check's coverage has the
known answer on logs made inside and outside the disturbance set."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.integrate import quad

from reach_ca.commands.cli import main
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import disturbance_input, level_model
from reach_ca.core.dynamics.models import Vehicle, discretise
from reach_ca.core.dynamics.quadrotor import rotation_from_euler_zyx
from reach_ca.core.identify.identify import IdentifyOptions, identify
from reach_ca.core.identify.series import LogStreams, Stream, align, segments
from reach_ca.core.identify.windows import model_check
from reach_ca.core.tubes.disturbance_term import TubeDisturbance, disturbance_geometry, disturbance_support
from reach_ca.logs.csvlog import read_csv_log, write_px4_csv
from reach_ca.logs.px4 import px4_streams, px4_topics

ROOT = Path(__file__).resolve().parents[1]
SMALL_QUAD = Vehicle.from_dict(yaml.safe_load((ROOT / "config/vehicles/small_quad.yaml").read_text()))
TRUTH = {"tau": (0.18, 0.26), "gain": (0.85, 0.95), "drag": (0.35, 0.5, 0.25), "bias": (0.6, -0.3, 0.1), "mass": 1.3}


def synthetic_log(duration=60.0, rate=100.0, seed=0, truth=TRUTH, yaw_rate=0.3, ground=2.0) -> LogStreams:
    """A flight with known parameters, written independently of the fits: the first-order loop
    per axis held per sample (exact), the rigid body's translation v' = T/m b - g e3 - D v + c with
    the exact thrust direction b, thrust holding height against tilt, RK2 at 10 substeps."""
    rng = np.random.default_rng(seed)
    dt, n = 1.0 / rate, int(duration * rate)
    tau, k = np.array(truth["tau"]), np.array(truth["gain"])
    drag, bias, m, g = np.array(truth["drag"]), np.array(truth["bias"]), truth["mass"], 9.81
    sp = np.repeat(rng.normal(0.0, 0.08, (n // 25 + 1, 2)), 25, axis=0)[:n]
    att = np.zeros((n, 3))
    a = np.exp(-dt / tau)
    for i in range(1, n):
        att[i, :2] = a * att[i - 1, :2] + (1 - a) * k * sp[i - 1]
    att[:, 2] = np.angle(np.exp(1j * (yaw_rate * dt * np.arange(n) + 2.5)))        # crosses +-pi
    b = rotation_from_euler_zyx(att[:, 0], att[:, 1], att[:, 2])[:, :, 2]
    vz_ref = np.repeat(rng.uniform(-1.0, 1.0, n // 300 + 1), 300)[:n]
    v = np.zeros((n, 3))
    p = np.zeros((n, 3))
    p[0, 2] = 10.0
    thrust = np.zeros(n)
    for i in range(n - 1):
        thrust[i] = m * (g + drag[2] * v[i, 2] - bias[2] + 1.5 * (vz_ref[i] - v[i, 2])) / b[i, 2]
        x = np.concatenate([p[i], v[i]])
        force = thrust[i] / m * b[i] - [0, 0, g] + bias

        def f(y, force=force):
            return np.concatenate([y[3:], force - drag * y[3:]])
        for _ in range(10):
            x = x + dt / 10 * f(x + dt / 20 * f(x))
        p[i + 1], v[i + 1] = x[:3], x[3:]
    thrust[-1] = thrust[-2]
    t = ground + dt * np.arange(n)
    pre = dt * np.arange(int(ground * rate))
    local = np.column_stack([p, v, np.ones(n), np.ones(n)])
    ground_local = np.column_stack([np.tile(p[0], (len(pre), 1)), np.zeros((len(pre), 3)), np.ones((len(pre), 2))])
    times = np.concatenate([pre, t])
    return LogStreams(attitude=Stream(times, np.vstack([np.tile(att[0], (len(pre), 1)), att])),
                      setpoint=Stream(t, np.column_stack([sp, att[:, 2]])), thrust=Stream(t, thrust),
                      local=Stream(times, np.vstack([ground_local, local])),
                      landed=Stream(times, np.concatenate([np.ones(len(pre)), np.zeros(n)])), thrust_unit="N",
                      source="synthetic")


@pytest.fixture(scope="module")
def log():
    return synthetic_log()


def test_identify_recovers_the_parameters_of_a_synthetic_log(log):
    ident = identify([align(log)], IdentifyOptions(min_airborne=10.0))
    for fit, tau, k in zip(ident.loops, TRUTH["tau"], TRUTH["gain"]):
        assert fit.tau == pytest.approx(tau, rel=0.03)
        assert fit.gain == pytest.approx(k, rel=0.03)
    tr = ident.translation
    np.testing.assert_allclose(tr.drag, TRUTH["drag"], rtol=0.05)
    np.testing.assert_allclose(tr.bias, TRUTH["bias"], atol=0.05)
    assert 1.0 / tr.thrust_scale == pytest.approx(TRUTH["mass"], rel=0.02)
    assert tr.kappa == pytest.approx(1.0, abs=0.02)


def test_angles_unwrap_through_180_degrees_and_dropouts_and_invalid_position_are_marked(log):
    s = align(log)
    assert np.max(np.abs(np.diff(s.attitude[:, 2]))) < 0.1          # the yaw crossed +-pi without a jump
    att = log.attitude
    keep = (att.t < 20.0) | (att.t > 20.5)                        # a 0.5 s dropout of the attitude
    local = log.local.values.copy()
    local[(log.local.t > 30.0) & (log.local.t < 35.0), 6] = 0.0    # no position fix, velocity still valid
    s2 = align(dataclasses.replace(log, attitude=Stream(att.t[keep], att.values[keep]),
                                   local=Stream(log.local.t, local)))
    in_gap = (s2.t > 20.05) & (s2.t < 20.45)
    assert not s2.valid[in_gap].any() and s2.valid[(s2.t > 25) & (s2.t < 29)].all()
    no_fix = (s2.t > 30.1) & (s2.t < 34.9)
    assert s2.valid[no_fix].all() and not s2.position_valid[no_fix].any()
    assert all(not (seg.start <= np.argmax(in_gap) < seg.stop) for seg in segments(s2))


def test_an_estimator_reset_ends_a_segment(log):
    counter = Stream(log.local.t, (log.local.t > 30.0).astype(float))
    s = align(dataclasses.replace(log, resets=counter))
    cuts = [seg.start for seg in segments(s)]
    assert any(abs(s.t[c] - 30.0) < 0.02 for c in cuts)


def test_csv_and_ulog_topics_round_trip(tmp_path, log):
    topics = px4_topics(log, max_thrust=30.0)
    write_px4_csv(topics, tmp_path / "flight")
    back = read_csv_log(tmp_path)
    assert back.thrust_unit == "normalised"
    a, b = align(log), align(back)
    n = min(len(a), len(b)) - 1          # microsecond timestamps may end the shared span a sample early
    np.testing.assert_allclose(b.attitude[:n], a.attitude[:n], atol=1e-6)
    np.testing.assert_allclose(b.setpoint[:n, :2], a.setpoint[:n, :2], atol=1e-6)
    np.testing.assert_allclose(b.velocity[:n], a.velocity[:n], atol=1e-6)
    np.testing.assert_allclose(back.thrust.values[:, 0] * 30.0, log.thrust.values[:, 0], rtol=1e-6)
    # Older PX4 logs: the setpoint as roll_body, pitch_body, yaw_body and the thrust as `thrust`.
    from reach_ca.core.dynamics.quadrotor import euler_zyx_from_rotation, quat_to_rotation
    old = {k: dict(v) for k, v in topics.items()}
    sp = old["vehicle_attitude_setpoint"]
    q = np.column_stack([sp.pop(f"q_d[{i}]") for i in range(4)])
    eul = euler_zyx_from_rotation(quat_to_rotation(q))
    sp.update(roll_body=eul[:, 0], pitch_body=eul[:, 1], yaw_body=eul[:, 2], thrust=-sp.pop("thrust_body[2]"))
    older = px4_streams(old, "old")
    np.testing.assert_allclose(older.setpoint.values, back.setpoint.values, atol=1e-6)
    np.testing.assert_allclose(older.thrust.values, back.thrust.values, atol=1e-9)


def test_the_ulog_reader_takes_the_primary_instance():
    from reach_ca.logs.ulog import ulog_topics

    class Data:
        def __init__(self, name, multi_id, value):
            self.name, self.multi_id, self.data = name, multi_id, {"timestamp": np.arange(3.0), "x": np.full(3, value)}
    topics = ulog_topics([Data("vehicle_local_position", 1, 1.0), Data("vehicle_local_position", 0, 0.0),
                          Data("sensor_combined", 0, 5.0)])
    assert list(topics) == ["vehicle_local_position"] and topics["vehicle_local_position"]["x"][0] == 0.0


def test_a_rosbag_of_the_package_topics_round_trips(tmp_path, log):
    pytest.importorskip("rosbags")
    from reach_ca.logs import read_log
    from reach_ca.logs.bag import write_bag
    short = dataclasses.replace(log, **{n: Stream(getattr(log, n).t[::4][:400], getattr(log, n).values[::4][:400])
                                       for n in ("attitude", "setpoint", "thrust", "local")})
    write_bag(tmp_path / "bag", short)
    back = read_log(tmp_path / "bag")
    a, b = align(short), align(back)
    np.testing.assert_allclose(b.attitude, a.attitude, atol=1e-9)
    np.testing.assert_allclose(b.velocity, a.velocity, atol=1e-9)
    np.testing.assert_allclose(b.thrust, a.thrust, atol=1e-9)


def _csv(tmp_path, logs, name="flight") -> Path:
    folder = tmp_path / name
    write_px4_csv(px4_topics(logs, 30.0), folder / name)
    return folder


def _refused(capsys, args, out: Path, code: int, words: str):
    assert main(args) == code
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    assert not out.exists()


def test_identify_refuses_a_log_without_a_setpoint(tmp_path, capsys, log):
    folder = _csv(tmp_path, log)
    (folder / "flight_vehicle_attitude_setpoint_0.csv").unlink()
    out = tmp_path / "v.yaml"
    _refused(capsys, ["identify", str(folder), "--out", str(out)], out, 1, "no setpoint, thrust data")


def test_identify_refuses_a_log_never_airborne(tmp_path, capsys, log):
    grounded = dataclasses.replace(log, landed=Stream(log.landed.t, np.ones(len(log.landed))))
    out = tmp_path / "v.yaml"
    _refused(capsys, ["identify", str(_csv(tmp_path, grounded)), "--out", str(out)], out, 1, "never airborne")


def test_identify_refuses_a_log_too_short(tmp_path, capsys):
    out = tmp_path / "v.yaml"
    short = synthetic_log(duration=12.0)
    _refused(capsys, ["identify", str(_csv(tmp_path, short)), "--out", str(out)], out, 1, "too short")


def test_identify_refuses_a_corrupt_file(tmp_path, capsys, log):
    folder = _csv(tmp_path, log)
    (folder / "flight_vehicle_local_position_0.csv").write_text("timestamp,x\n1,2,3\nnot,numbers\n")
    out = tmp_path / "v.yaml"
    _refused(capsys, ["identify", str(folder), "--out", str(out)], out, 2, "not a ulog2csv file")
    pytest.importorskip("pyulog")
    bad = tmp_path / "bad.ulg"
    bad.write_bytes(b"ULog\x01\x12garbage" * 10)
    _refused(capsys, ["identify", str(bad), "--out", str(out)], out, 2, "not a readable ULog file")


def test_identify_writes_a_vehicle_file_the_package_loads(tmp_path, capsys, log):
    out = tmp_path / "v.yaml"
    assert main(["identify", str(_csv(tmp_path, log)), "--out", str(out), "--mass", "1.3"]) == 0
    v = Vehicle.from_dict(yaml.safe_load(out.read_text()))
    assert v.input_level == "attitude" and v.disturbance.quantile == 0.99
    np.testing.assert_allclose(v.drag, TRUTH["drag"], rtol=0.05)
    np.testing.assert_allclose(v.inner_loop.tau, TRUTH["tau"], rtol=0.03)
    assert "# drag: fitted on" in out.read_text()


def test_the_disturbance_support_model_check_uses_matches_adaptive_quadrature():
    """model-check's tube: the tubes' disturbance support with three nodes per sample, along
    position directions fixed over time and along one direction per time."""
    model = level_model(dataclasses.replace(SMALL_QUAD, drag=(0.4, 0.4, 0.2)), (3.0, 1.0, 0.0))
    dt, steps = 0.02, 100
    root = np.diag([0.3, 0.2, 0.4])
    dg = disturbance_geometry(model, TubeDisturbance(disturbance_input(model), np.zeros(3), root @ root), dt, steps,
                              0.0, 3)
    dirs = np.array([[1.0, 0.0, 0.0], [0.6, 0.8, 0.0], [0.0, 0.6, -0.8]])
    lifted = dirs @ model.C
    ks = np.array([steps // 2, steps])
    rho = disturbance_support(dg, np.zeros(3), lifted, ks)
    per_time = disturbance_support(dg, np.zeros(3), np.stack([lifted, lifted]), ks)
    np.testing.assert_allclose(per_time, rho, rtol=1e-12)
    from scipy.linalg import expm
    for i, k in enumerate(ks):
        for j, l in enumerate(dirs):
            exact, _ = quad(lambda s, l=l: np.linalg.norm(root @ (expm(model.A * s)[0:3, 3:6].T @ l)), 0.0,
                            k * dt, epsabs=1e-12, epsrel=1e-10)
            assert rho[i, j] == pytest.approx(exact, rel=1e-6)


def _level_log(w_scale: float, seed: int = 0, duration: float = 30.0) -> tuple[LogStreams, Vehicle]:
    """A log flown by the attitude level's linear model itself (ZOH exact) with a disturbance
    w(t) = centre + w_scale * (a point of W's boundary), piecewise constant. No drag: every trim
    is then the hover's, so the model model-check flies from each window is the one that flew."""
    rng = np.random.default_rng(seed)
    w = Disturbance.from_bound((0.3, 0.3, 0.2), (0.1, 0.0, 0.0), 0.99)
    vehicle = dataclasses.replace(SMALL_QUAD, drag=(0.0, 0.0, 0.0), disturbance=w)
    model = level_model(vehicle)
    dt, n = 0.02, int(duration / 0.02)
    phi, gam = discretise(model, dt)
    e = np.zeros((model.n, 3))
    e[3:6] = np.eye(3)
    from reach_ca.core.dynamics.models import LinearModel
    gw = LinearModel(model.A, e).input_gain(dt)
    u = np.repeat(rng.normal(0.0, [0.2, 0.01, 0.01], (n // 20 + 1, 3)), 20, axis=0)[:n]
    dirs = rng.normal(size=(n // 50 + 1, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    w = vehicle.disturbance.center + w_scale * np.repeat(dirs, 50, axis=0)[:n] * np.array([0.3, 0.3, 0.2])
    x = np.zeros((n, model.n))
    x[0, 2], x[0, -1] = 10.0, 1.0
    for i in range(n - 1):
        x[i + 1] = phi @ x[i] + gam @ u[i] + gw @ w[i]
    t = dt * np.arange(n)
    ones = np.ones(n)
    logs = LogStreams(attitude=Stream(t, np.column_stack([x[:, 6:8], 0 * t])),
                      setpoint=Stream(t, np.column_stack([u[:, 1:3], 0 * t])),
                      thrust=Stream(t, u[:, 0] + vehicle.hover_thrust),
                      local=Stream(t, np.column_stack([x[:, 0:6], ones, ones])), landed=Stream(t, 0 * t),
                      source=f"level model, w at {w_scale:g} of W")
    return logs, vehicle


def test_model_check_covers_every_window_of_a_log_made_inside_w():
    logs, vehicle = _level_log(0.9)
    check = model_check([align(logs)], vehicle, horizon=5.0, stride=1.0, noise=(0.0, 0.0))
    assert len(check.windows) >= 20 and check.coverage == 1.0


def test_model_check_fails_a_log_with_a_disturbance_outside_w(tmp_path, capsys):
    logs, vehicle = _level_log(2.5)
    check = model_check([align(logs)], vehicle, horizon=5.0, stride=1.0, noise=(0.0, 0.0))
    assert check.coverage < 0.5
    folder = _csv(tmp_path, logs)
    vfile = tmp_path / "v.yaml"
    from reach_ca.core.identify.vehicle import vehicle_to_dict
    vfile.write_text(yaml.safe_dump(vehicle_to_dict(dataclasses.replace(vehicle, controller=dataclasses.replace(
        vehicle.controller, max_thrust=30.0)))))
    assert main(["model-check", str(folder), "--vehicle", str(vfile), "--noise", "0,0"]) == 1
    assert "BELOW" in capsys.readouterr().out


def test_identify_at_the_acceleration_level_recovers_the_acceleration_time_constant(log):
    """The setpoint a_c that a first-order response a' = (a_c - a) / tau_a turns into the log's
    thrust acceleration a: a_c = a + tau_a a' (held per sample, so the fit sees a held setpoint)."""
    tau_a, dt = 0.15, 0.01
    s = align(log)
    b = rotation_from_euler_zyx(s.attitude[:, 0], s.attitude[:, 1], s.attitude[:, 2])[:, :, 2]
    a = s.thrust[:, None] / TRUTH["mass"] * b - np.array([0.0, 0.0, 9.81])
    # Exact for a held setpoint: a[i+1] = e a[i] + (1 - e) a_c[i], e = exp(-dt / tau_a).
    e = np.exp(-dt / tau_a)
    a_c = np.vstack([(a[1:] - e * a[:-1]) / (1 - e), a[-1:]])
    logs = dataclasses.replace(log, accel_setpoint=Stream(s.t, a_c))
    ident = identify([align(logs, "acceleration")], IdentifyOptions(level="acceleration", min_airborne=10.0))
    for fit in ident.loops[:2]:
        assert fit.tau == pytest.approx(tau_a, rel=0.05), fit
