"""Messages <-> core values (reach_ca.interface.convert): round trips, every rejection, and a property
test over arbitrary Odometry contents. References are built here from first principles and
scipy.spatial.transform, not from the module under test."""

import math

import numpy as np
import pytest

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from scipy.spatial.transform import Rotation
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker

from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.tracks import Track
from reach_ca.interface.convert import (
    diagnostic_status,
    ego_to_odometry,
    hover_inputs_to_wrench,
    joint_trajectory_to_tube,
    multiarray_to_shape,
    odometry_to_ego,
    odometry_to_track,
    outline_markers,
    shape_to_multiarray,
    track_to_odometry,
    tube_to_joint_trajectory,
    wrench_to_hover_inputs,
)
from reach_ca.interface.contract import TUBE_JOINTS
from reach_ca.interface.stamps import duration_to_seconds, seconds_to_duration, seconds_to_stamp, stamp_to_seconds
from reach_ca.interface.validation import ODOMETRY_REASONS, OdometryValidator, REASONS, Rejected

WORLD = "world"
NOW = 1000.0
HOVER = 0.5 * 9.81
MBAR = np.array([[4.0, 0.0, 0.0], [0.0, 2.5e-5, 1e-6], [0.0, 1e-6, 2.5e-5]])


def quat_wxyz(roll, pitch, yaw):
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll), from scipy (which stores x, y, z, w)."""
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    return np.array([w, x, y, z])


def random_psd(rng, n, scale=1.0):
    a = rng.normal(size=(n, n)) * scale
    return a @ a.T + 1e-3 * scale**2 * np.eye(n)


def validator(**kw):
    args = dict(world_frame=WORLD, max_future=0.5, max_sigma_pos=100.0, max_sigma_vel=50.0, quat_tolerance=1e-3)
    args.update(kw)
    return OdometryValidator(**args)


def good_odometry(stamp=NOW - 0.1, child="ego"):
    """A valid message: yawed and tilted, PSD covariances with cross terms."""
    rng = np.random.default_rng(7)
    return ego_to_odometry(stamp, [1.0, -2.0, 3.0], [0.5, 1.5, -0.2], quat_wxyz(0.1, -0.05, 1.2),
                           [0.3, -0.2, 0.1], random_psd(rng, 6, 0.1), random_psd(rng, 6, 0.1), WORLD, child)


# ---------------------------------------------------------------------------------------- time

@pytest.mark.parametrize("t", [0.0, 0.25, 123.456789, 1_700_000_000.5, 2.999999999])
def test_stamp_round_trip(t):
    stamp = seconds_to_stamp(t)
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert stamp_to_seconds(stamp) == pytest.approx(t, abs=1e-12 + 1e-16 * t)


def test_stamp_rounds_to_nearest_ns_and_carries():
    stamp = seconds_to_stamp(4.9999999999)
    assert (stamp.sec, stamp.nanosec) == (5, 0)
    assert duration_to_seconds(seconds_to_duration(-0.25)) == -0.25
    assert (seconds_to_duration(-0.25).sec, seconds_to_duration(-0.25).nanosec) == (-1, 750_000_000)


@pytest.mark.parametrize("t", [-1.0, math.nan, math.inf, 2.0**31])
def test_bad_stamp_refused(t):
    with pytest.raises(InvalidInput):
        seconds_to_stamp(t)


# ---------------------------------------------------------------------------- odometry round trips

def expected_ego_covariance(pose_cov, twist_cov_child, rot):
    """Tp P Tp' + Tt S Tt' with the maps from (pose vars, twist vars) to the 10 hover states."""
    tp = np.zeros((10, 6))
    tp[[0, 1, 2, 6, 7], [0, 1, 2, 3, 4]] = 1.0
    tt = np.zeros((10, 6))
    tt[3:6, 0:3] = rot
    tt[8, 3] = tt[9, 4] = 1.0
    return tp @ pose_cov @ tp.T + tt @ twist_cov_child @ tt.T


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.1, -0.2, math.pi / 2), (-0.3, 0.25, -2.5)])
def test_ego_round_trip(angles):
    rng = np.random.default_rng(1)
    p, v, w = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    pose_cov, twist_cov = random_psd(rng, 6, 0.2), random_psd(rng, 6, 0.2)
    q = quat_wxyz(*angles)
    msg = ego_to_odometry(42.5, p, v, q, w, pose_cov, twist_cov, WORLD, "ego")
    assert (msg.header.frame_id, msg.child_frame_id) == (WORLD, "ego")
    ego = odometry_to_ego(validator().check(msg, now=43.0))
    rot = Rotation.from_euler("ZYX", angles[::-1]).as_matrix()
    np.testing.assert_allclose(ego.state, np.concatenate([p, v, angles[:2], w[:2]]), atol=1e-12)
    np.testing.assert_allclose(ego.covariance, expected_ego_covariance(pose_cov, twist_cov, rot), atol=1e-12)
    assert ego.stamp == 42.5


def test_yawed_vehicle_flying_body_x_has_world_velocity_y():
    """Twist is in the child frame (REP-105): yaw 90 deg, body-x forward at 2 m/s is world +y."""
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = WORLD, "ego"
    msg.header.stamp = Time(sec=10, nanosec=0)
    msg.pose.pose.orientation.w = msg.pose.pose.orientation.z = math.sqrt(0.5)
    msg.twist.twist.linear.x = 2.0
    msg.pose.covariance = np.diag([0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-4]).reshape(36)
    msg.twist.covariance = np.diag([0.04, 0.01, 0.0025, 1e-4, 1e-4, 1e-4]).reshape(36)
    valid = validator().check(msg, now=10.0)
    np.testing.assert_allclose(valid.velocity_world, [0.0, 2.0, 0.0], atol=1e-15)
    ego = odometry_to_ego(valid)
    np.testing.assert_allclose(ego.state[3:6], [0.0, 2.0, 0.0], atol=1e-15)
    # body-x variance (0.04) is world-y variance after the rotation
    np.testing.assert_allclose(np.diag(ego.covariance)[3:6], [0.01, 0.04, 0.0025], atol=1e-15)
    track = odometry_to_track(valid)
    np.testing.assert_allclose(track.velocity, [0.0, 2.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.diag(track.covariance)[3:], [0.01, 0.04, 0.0025], atol=1e-15)
    # and the builder writes the body-frame twist
    out = ego_to_odometry(10.0, [0, 0, 0], [0.0, 2.0, 0.0], [math.sqrt(0.5), 0, 0, math.sqrt(0.5)],
                          [0, 0, 0], np.eye(6), np.eye(6), WORLD, "ego")
    lin = out.twist.twist.linear
    np.testing.assert_allclose([lin.x, lin.y, lin.z], [2.0, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, 2.0])
def test_track_round_trip(yaw):
    rng = np.random.default_rng(2)
    cov = np.zeros((6, 6))
    cov[:3, :3], cov[3:, 3:] = random_psd(rng, 3, 0.5), random_psd(rng, 3, 0.3)
    track = Track("intruder_7", 55.125, rng.normal(size=3), rng.normal(size=3), cov,
                  model="quadrotor", accel_sigma=0.2, beta=0.5)
    msg = track_to_odometry(track, WORLD, quaternion=quat_wxyz(0.0, 0.0, yaw))
    assert msg.child_frame_id == "intruder_7"
    back = odometry_to_track(validator().check(msg, now=56.0), "quadrotor", 0.2, 0.5)
    assert (back.track_id, back.stamp, back.model, back.accel_sigma, back.beta) == \
        ("intruder_7", 55.125, "quadrotor", 0.2, 0.5)
    np.testing.assert_allclose(back.position, track.position, atol=1e-12)
    np.testing.assert_allclose(back.velocity, track.velocity, atol=1e-12)
    np.testing.assert_allclose(back.covariance, track.covariance, atol=1e-12)


def test_track_with_cross_covariance_refused():
    cov = np.eye(6)
    cov[0, 3] = cov[3, 0] = 0.5
    with pytest.raises(InvalidInput, match="correlation"):
        track_to_odometry(Track("t", 1.0, np.zeros(3), np.zeros(3), cov), WORLD)


def test_euler_angles_match_scipy():
    msg = good_odometry()
    valid = validator().check(msg, now=NOW)
    o = msg.pose.pose.orientation
    yaw, pitch, roll = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_euler("ZYX")
    np.testing.assert_allclose(valid.euler_zyx, [roll, pitch, yaw], atol=1e-12)
    np.testing.assert_allclose(valid.euler_zyx, [0.1, -0.05, 1.2], atol=1e-12)


def test_quaternion_within_tolerance_is_normalised():
    msg = good_odometry()
    o = msg.pose.pose.orientation
    o.w, o.x, o.y, o.z = (1.0005 * c for c in (o.w, o.x, o.y, o.z))
    valid = validator().check(msg, now=NOW)
    assert np.linalg.norm(valid.quaternion) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(valid.rotation.T @ valid.rotation, np.eye(3), atol=1e-14)


def test_rounding_level_negative_eigenvalue_is_projected():
    msg = good_odometry()
    c = np.diag([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    c[3, 3] = -1e-14  # rounding from an upstream R S R'
    msg.pose.covariance = c.reshape(36)
    with pytest.raises(Rejected) as exc:
        validator().check(msg, now=NOW)
    assert exc.value.reason == "covariance_negative_diagonal"
    c[3, 3] = 1e-3
    c[3, 4] = c[4, 3] = 1e-8  # (3, 4) block [[1e-3, 1e-8], [1e-8, 0]]: eigenvalue -1e-13, relatively 1e-13
    msg.pose.covariance = c.reshape(36)
    valid = validator().check(msg, now=NOW)
    assert np.linalg.eigvalsh(valid.pose_covariance)[0] >= -1e-16


# ------------------------------------------------------------------------------------ rejections

def _set_cov(field, fn):
    def mutate(msg):
        c = np.array(getattr(msg, field).covariance).reshape(6, 6)
        getattr(msg, field).covariance = fn(c).reshape(36)
    return mutate


def _entry(i, j, value, sym=False):
    def fn(c):
        c[i, j] = value
        if sym:
            c[j, i] = value
        return c
    return fn


def _zero_block(lo, hi):
    def fn(c):
        c[lo:hi, :] = 0.0
        c[:, lo:hi] = 0.0
        return c
    return fn


def _set(path, value):
    def mutate(msg):
        obj = msg
        parts = path.split(".")
        for part in parts[:-1]:
            obj = getattr(obj, part)
        setattr(obj, parts[-1], value)
    return mutate


def _quat(w, x, y, z):
    def mutate(msg):
        o = msg.pose.pose.orientation
        o.w, o.x, o.y, o.z = w, x, y, z
    return mutate


def _overflowing_twist(msg):
    o = msg.pose.pose.orientation
    row = Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix()[0]
    t = msg.twist.twist.linear
    t.x, t.y, t.z = 1.7e308 * np.sign(row)  # world x = 1.7e308 * sum |R_0j| > max float


CASES = [
    ("non_finite", _set("pose.pose.position.x", math.nan)),
    ("non_finite", _set("twist.twist.angular.z", -math.inf)),
    ("non_finite", _quat(math.nan, 0.0, 0.0, 0.0)),
    ("non_finite", _set_cov("pose", _entry(2, 2, math.inf))),
    ("non_finite", _set_cov("twist", _entry(5, 1, math.nan))),
    ("non_finite", _overflowing_twist),  # finite in the body frame, overflows in the world frame
    ("quaternion_norm", _quat(0.0, 0.0, 0.0, 0.0)),
    ("quaternion_norm", _quat(1.1, 0.0, 0.0, 0.0)),
    ("covariance_asymmetric", _set_cov("pose", _entry(0, 1, 0.5))),
    ("covariance_asymmetric", _set_cov("twist", _entry(4, 2, -0.3))),
    ("covariance_negative_diagonal", _set_cov("pose", _entry(4, 4, -0.01))),
    ("covariance_negative_diagonal", _set_cov("twist", _entry(0, 0, -1.0))),
    ("covariance_not_psd", _set_cov("pose", _entry(0, 1, 10.0, sym=True))),
    ("covariance_not_psd", _set_cov("twist", _entry(3, 5, 10.0, sym=True))),
    ("covariance_zero", _set_cov("pose", lambda c: np.zeros((6, 6)))),
    ("covariance_zero", _set_cov("pose", _zero_block(0, 3))),
    ("covariance_zero", _set_cov("twist", _zero_block(0, 3))),
    ("covariance_too_large", _set_cov("pose", lambda c: c + np.diag([0, 0, 1e6, 0, 0, 0]))),
    ("covariance_too_large", _set_cov("twist", lambda c: c + np.diag([0, 1e4, 0, 0, 0, 0]))),
    ("frame_id", _set("header.frame_id", "map")),
    ("frame_id", _set("header.frame_id", "")),
    ("child_frame_id", _set("child_frame_id", "")),
    ("child_frame_id", _set("child_frame_id", WORLD)),
    ("stamp_invalid", _set("header.stamp", Time(sec=-5, nanosec=0))),
    ("stamp_invalid", _set("header.stamp", Time(sec=999, nanosec=1_000_000_000))),
    ("stamp_zero", _set("header.stamp", Time(sec=0, nanosec=0))),
    ("stamp_future", _set("header.stamp", Time(sec=1000, nanosec=600_000_000))),
    ("stamp_backwards", _set("header.stamp", Time(sec=999, nanosec=0))),
    ("stamp_duplicate", _set("header.stamp", Time(sec=999, nanosec=500_000_000))),
]


def test_every_odometry_reason_has_a_case():
    assert {reason for reason, _ in CASES} | {"no_clock"} == set(ODOMETRY_REASONS)
    assert len(set(REASONS)) == len(REASONS)


def test_an_unset_clock_is_named_not_called_a_future_stamp():
    """On sim time before the first /clock the node's clock reads 0: every estimate is refused
    with that reason (an operator then looks at /clock, not at the sender's stamps), and nothing
    is stored, so the first estimate after the clock starts is accepted."""
    v = validator()
    with pytest.raises(Rejected) as exc:
        v.check(good_odometry(stamp=999.5), now=0.0)
    assert exc.value.reason == "no_clock" and "/clock" in exc.value.detail
    assert v.last_stamps == {} and v.counts["no_clock"] == 1
    assert v.check(good_odometry(stamp=999.5), now=NOW).stamp == pytest.approx(999.5)


@pytest.mark.parametrize("reason,mutate", CASES, ids=[f"{r}-{i}" for i, (r, _) in enumerate(CASES)])
def test_rejection_reason_counted_and_state_unchanged(reason, mutate):
    v = validator(max_sigma_angle=1.0)
    v.check(good_odometry(stamp=999.5), now=NOW)  # the stored state: ego at 999.5 s
    before_stamps, before_counts = v.last_stamps, dict(v.counts)
    msg = good_odometry(stamp=999.75)
    mutate(msg)
    with pytest.raises(Rejected) as exc:
        v.check(msg, now=NOW)
    assert exc.value.reason == reason
    assert exc.value.detail and "expected" in exc.value.detail
    assert v.last_stamps == before_stamps
    assert v.counts == {**before_counts, reason: before_counts[reason] + 1}
    assert v.accepted == 1
    # the rejection did not disturb the stream: the next good message passes
    v.check(good_odometry(stamp=999.8), now=NOW)
    assert v.last_stamp("ego") == pytest.approx(999.8, abs=1e-12)


def test_angle_and_rate_bounds_when_configured():
    """Roll/pitch and their rates are bounded when configured; yaw is not (the hover model holds
    it at zero, and a large yaw variance is how ROS says "yaw unknown")."""
    msg = good_odometry()
    _set_cov("pose", lambda c: c + np.diag([0, 0, 0, 25.0, 0, 0]))(msg)
    validator().check(msg, now=NOW)  # unbounded by default (a tracker may not know its attitude)
    with pytest.raises(Rejected, match="roll/pitch") as exc:
        validator(max_sigma_angle=1.0).check(msg, now=NOW)
    assert exc.value.reason == "covariance_too_large"
    msg = good_odometry()
    _set_cov("pose", lambda c: c + np.diag([0, 0, 0, 0, 0, 1e6]))(msg)
    validator(max_sigma_angle=1.0).check(msg, now=NOW)
    msg = good_odometry()
    _set_cov("twist", lambda c: c + np.diag([0, 0, 0, 100.0, 0, 0]))(msg)
    with pytest.raises(Rejected, match="rate"):
        validator(max_sigma_rate=2.0).check(msg, now=NOW)


def test_stamps_are_kept_per_source_and_reset():
    v = validator()
    v.check(good_odometry(stamp=999.0, child="a"), now=NOW)
    v.check(good_odometry(stamp=998.0, child="b"), now=NOW)  # older, but another source
    assert v.last_stamps == {"a": 999.0, "b": 998.0}
    with pytest.raises(Rejected):
        v.check(good_odometry(stamp=998.5, child="a"), now=NOW)
    v.reset("a")
    v.check(good_odometry(stamp=998.5, child="a"), now=NOW)
    v.reset()
    assert v.last_stamps == {}


@pytest.mark.parametrize("kw", [dict(world_frame=""), dict(max_future=-1.0), dict(max_sigma_pos=0.0),
                                dict(max_sigma_vel=math.nan), dict(quat_tolerance=1.0),
                                dict(max_sigma_angle=-1.0)])
def test_bad_validator_configuration_refused(kw):
    with pytest.raises(InvalidInput):
        validator(**kw)


def test_rejected_needs_a_known_reason():
    with pytest.raises(ValueError):
        Rejected("something_else", "detail")
    err = Rejected("frame_id", "header.frame_id is 'map'; expected 'world'")
    assert isinstance(err, InvalidInput) and str(err).startswith("frame_id: ")


# ------------------------------------------------------------------------------ property test

WILD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e300, -1e300, 1e-300, 1e154, -1.7e308, math.nan, math.inf, -math.inf]),
)
NICE = st.floats(-100.0, 100.0)
ANY = st.one_of(NICE, WILD)


@st.composite
def covariances(draw, plausible):
    kinds = ["psd"] if plausible else ["psd", "psd_scaled", "diag", "arbitrary", "zero", "psd_poked"]
    kind = draw(st.sampled_from(kinds))
    if kind == "arbitrary":
        return np.array(draw(st.lists(ANY, min_size=36, max_size=36)))
    if kind == "zero":
        return np.zeros(36)
    if kind == "diag":
        return np.diag(draw(st.lists(ANY, min_size=6, max_size=6))).reshape(36)
    a = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=36, max_size=36))).reshape(6, 6)
    a[:, draw(st.integers(0, 5))] *= draw(st.sampled_from([1.0, 0.0, 1e-8]))  # rank-deficient or not
    c = a @ a.T * draw(st.sampled_from([1.0, 1e-4, 1e-12] if plausible else [1e200, 1e-200, 1e150, 1e-320]))
    if kind == "psd_poked":
        c[draw(st.integers(0, 5)), draw(st.integers(0, 5))] = draw(ANY)
    return c.reshape(36)


@st.composite
def unit_quaternions(draw, near=0.0):
    """A random unit quaternion, scaled by a factor in [1 - near, 1 + near]."""
    q = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4)))
    q = np.array([1.0, 0.0, 0.0, 0.0]) if np.linalg.norm(q) < 1e-3 else q / np.linalg.norm(q)
    return list(q * (draw(st.floats(1 - near, 1 + near)) if near else 1.0))


def _fill(msg, frame, child, stamp, p, q, lin, ang, pose_cov, twist_cov):
    msg.header.frame_id, msg.child_frame_id, msg.header.stamp = frame, child, stamp
    pos, o, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    pos.x, pos.y, pos.z = p
    o.w, o.x, o.y, o.z = q
    t.linear.x, t.linear.y, t.linear.z = lin
    t.angular.x, t.angular.y, t.angular.z = ang
    msg.pose.covariance, msg.twist.covariance = pose_cov, twist_cov
    return msg


VEC3_ANY = st.lists(ANY, min_size=3, max_size=3)


@st.composite
def arbitrary_odometry(draw):
    """Every field arbitrary: frames, stamps (any int32 / uint32), NaN, inf, huge, any quaternion."""
    q = draw(st.one_of(unit_quaternions(), unit_quaternions(near=2e-3), st.lists(ANY, min_size=4, max_size=4)))
    stamp = Time(sec=draw(st.integers(-2**31, 2**31 - 1)), nanosec=draw(st.integers(0, 2**32 - 1)))
    return _fill(Odometry(), draw(st.sampled_from([WORLD, "map", "", "/world"])),
                 draw(st.sampled_from(["ego", "intruder_1", "", WORLD])), stamp,
                 draw(VEC3_ANY), q, draw(VEC3_ANY), draw(VEC3_ANY),
                 draw(covariances(plausible=False)), draw(covariances(plausible=False)))


FAULTS = ["none", "position", "quaternion", "linear", "angular", "pose_cov", "twist_cov", "stamp", "frame", "child"]


@st.composite
def plausible_odometry_with_faults(draw):
    """A plausible message, then 0 to 2 of its fields replaced by arbitrary ones."""
    faults = set(draw(st.lists(st.sampled_from(FAULTS), max_size=2)))
    nice3 = st.lists(NICE, min_size=3, max_size=3)
    frame = draw(st.sampled_from(["map", "", "/world"])) if "frame" in faults else WORLD
    child = draw(st.sampled_from(["", WORLD])) if "child" in faults else draw(st.sampled_from(["ego", "intruder_1"]))
    sec = draw(st.integers(-2**31, 2**31 - 1) if "stamp" in faults else st.integers(998, 1000))
    stamp = Time(sec=sec, nanosec=draw(st.integers(0, 2**32 - 1 if "stamp" in faults else 999_999_999)))
    q = draw(st.lists(ANY, min_size=4, max_size=4) if "quaternion" in faults
             else st.one_of(unit_quaternions(), unit_quaternions(near=9e-4)))
    vec = {name: draw(VEC3_ANY if name in faults else nice3) for name in ("position", "linear", "angular")}
    covs = {name: draw(covariances(plausible=name not in faults)) for name in ("pose_cov", "twist_cov")}
    return _fill(Odometry(), frame, child, stamp, vec["position"], q, vec["linear"], vec["angular"],
                 covs["pose_cov"], covs["twist_cov"])


def _assert_psd(c):
    assert np.all(np.isfinite(c))
    np.testing.assert_array_equal(c, c.T)
    w = np.linalg.eigvalsh(c / max(np.max(np.abs(c)), 1e-300))
    assert w[0] >= -1e-9 * max(w[-1], 0.0)


@settings(max_examples=800, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(arbitrary_odometry(), *[plausible_odometry_with_faults()] * 3), st.booleans())
def test_check_returns_valid_finite_values_or_rejects_with_a_reason(msg, bounded):
    v = validator(max_sigma_angle=3.0 if bounded else None, max_sigma_rate=10.0 if bounded else None)
    v.check(good_odometry(stamp=999.5), now=NOW)
    before_stamps, before_counts = v.last_stamps, dict(v.counts)
    try:
        valid = v.check(msg, now=NOW)
    except Rejected as exc:
        event(exc.reason)
        assert exc.reason in REASONS and exc.detail
        assert v.last_stamps == before_stamps
        assert v.counts == {**before_counts, exc.reason: before_counts[exc.reason] + 1}
        return
    event("accepted")
    assert v.last_stamp(msg.child_frame_id) == valid.stamp
    ego = odometry_to_ego(valid)
    track = odometry_to_track(valid)
    for arr in (ego.state, track.mean, valid.quaternion, valid.rotation):
        assert np.all(np.isfinite(arr))
    for c in (ego.covariance, track.covariance, valid.pose_covariance, valid.twist_covariance_world):
        _assert_psd(c)
    assert np.linalg.norm(valid.quaternion) == pytest.approx(1.0, abs=1e-12)


# ---------------------------------------------------------------------------------------- tube

def make_tube(steps=20, dt=0.25, seed=3):
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(0.0, 1.0, steps)
    alpha[0], alpha[-1] = 0.0, 1.0
    centers = rng.normal(size=(steps, 3)) * np.sqrt(np.diag(MBAR)) * 0.3
    return ControlTube(dt, centers, alpha, MBAR)


@pytest.mark.parametrize("dt,start", [(0.25, 1234.5678), (0.1, 17.000000001), (0.05, 1_700_000_000.25)])
def test_tube_round_trip(dt, start):
    tube = make_tube(dt=dt)
    msg = tube_to_joint_trajectory(tube, start, HOVER, "ego/base_link")
    shape_msg = shape_to_multiarray(MBAR)
    for shape in (shape_msg, MBAR):
        t0, back = joint_trajectory_to_tube(msg, shape, HOVER)
        assert t0 == pytest.approx(start, abs=1e-12 + 1e-16 * start)
        assert back.dt == pytest.approx(dt, abs=1e-12)
        np.testing.assert_allclose(back.centers, tube.centers, rtol=0, atol=1e-12)
        np.testing.assert_allclose(back.alpha, tube.alpha, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(back.shape, MBAR)


def test_tube_message_follows_the_contract():
    tube = make_tube(steps=4)
    msg = tube_to_joint_trajectory(tube, 5.0, HOVER, "base_link")
    assert list(msg.joint_names) == ["thrust", "torque_x", "torque_y"] == list(TUBE_JOINTS)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (5, 0, "base_link")
    for k, point in enumerate(msg.points):
        assert duration_to_seconds(point.time_from_start) == k * 0.25
        np.testing.assert_allclose(point.positions, tube.centers[k] + [HOVER, 0.0, 0.0], atol=1e-15)
        np.testing.assert_allclose(point.effort, np.sqrt(tube.alpha[k] * np.diag(MBAR)), rtol=1e-15)
        assert len(point.velocities) == 0 and len(point.accelerations) == 0
    shape = shape_to_multiarray(MBAR)
    assert [(d.label, d.size, d.stride) for d in shape.layout.dim] == [("rows", 3, 9), ("cols", 3, 3)]
    np.testing.assert_array_equal(np.array(shape.data).reshape(3, 3), MBAR)
    np.testing.assert_array_equal(multiarray_to_shape(shape), MBAR)


def test_one_point_tube_needs_dt():
    msg = tube_to_joint_trajectory(make_tube(steps=1), 5.0, HOVER, "base_link")
    with pytest.raises(Rejected) as exc:
        joint_trajectory_to_tube(msg, MBAR, HOVER)
    assert exc.value.reason == "time_from_start"
    _, tube = joint_trajectory_to_tube(msg, MBAR, HOVER, dt=0.25)
    assert tube.steps == 1 and tube.dt == 0.25


def _point(k, attr, value):
    def mutate(msg):
        setattr(msg.points[k], attr, value)
    return mutate


def _scale_effort(k, i, factor):
    def mutate(msg):
        e = list(msg.points[k].effort)
        e[i] *= factor
        msg.points[k].effort = e
    return mutate


TUBE_CASES = [
    ("joint_names", lambda m: setattr(m, "joint_names", ["thrust", "torque_y", "torque_x"])),
    ("joint_names", lambda m: setattr(m, "joint_names", ["thrust", "torque_x"])),
    ("trajectory_empty", lambda m: setattr(m, "points", [])),
    ("point_size", _point(2, "positions", [1.0, 2.0])),
    ("point_size", _point(0, "effort", [])),
    ("non_finite", _point(3, "positions", [math.nan, 0.0, 0.0])),
    ("non_finite", _point(1, "effort", [0.1, math.inf, 0.0])),
    ("time_from_start", _point(3, "time_from_start", Duration(sec=0, nanosec=760_000_000))),
    ("time_from_start", _point(0, "time_from_start", Duration(sec=0, nanosec=10_000_000))),
    ("time_from_start", lambda m: [setattr(p, "time_from_start", Duration()) for p in m.points]),
    ("effort_negative", _point(2, "effort", [-0.1, 0.0, 0.0])),
    ("alpha_mismatch", _scale_effort(4, 1, 1.01)),
    ("alpha_mismatch", _point(5, "effort", [1e200, 1e200, 1e200])),  # alpha = inf on every axis: inf - inf
    ("alpha_range", lambda m: [_scale_effort(len(m.points) - 1, i, 1.001)(m) for i in range(3)]),
]


@pytest.mark.parametrize("reason,mutate", TUBE_CASES, ids=[f"{r}-{i}" for i, (r, _) in enumerate(TUBE_CASES)])
def test_tube_rejections(reason, mutate):
    msg = tube_to_joint_trajectory(make_tube(steps=8), 5.0, HOVER, "base_link")
    mutate(msg)
    with pytest.raises(Rejected) as exc:
        joint_trajectory_to_tube(msg, MBAR, HOVER)
    assert exc.value.reason == reason and "expected" in exc.value.detail


@pytest.mark.parametrize("reason,shape", [
    ("shape_layout", np.eye(2)),
    ("non_finite", np.diag([1.0, math.nan, 1.0])),
    ("shape_invalid", np.diag([1.0, 0.0, 1.0])),
    ("shape_invalid", np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
])
def test_bad_shape_rejected(reason, shape):
    msg = tube_to_joint_trajectory(make_tube(steps=3), 5.0, HOVER, "base_link")
    with pytest.raises(Rejected) as exc:
        joint_trajectory_to_tube(msg, shape, HOVER)
    assert exc.value.reason == reason


def test_bad_shape_layout_rejected():
    msg = shape_to_multiarray(MBAR)
    msg.layout.dim = []
    with pytest.raises(Rejected) as exc:
        multiarray_to_shape(msg)
    assert exc.value.reason == "shape_layout"
    short = Float64MultiArray(layout=shape_to_multiarray(MBAR).layout, data=[1.0] * 8)
    with pytest.raises(Rejected):
        multiarray_to_shape(short)


# -------------------------------------------------------------------------- wrench, diag, markers

def test_wrench_round_trip():
    u = np.array([-0.7, 1e-3, -2e-3])
    msg = hover_inputs_to_wrench(u, HOVER, 3.5, "ego/base_link")
    assert msg.wrench.force.z == pytest.approx(HOVER - 0.7)
    assert (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.torque.z) == (0.0, 0.0, 0.0)
    assert msg.header.frame_id == "ego/base_link" and stamp_to_seconds(msg.header.stamp) == 3.5
    np.testing.assert_allclose(wrench_to_hover_inputs(msg, HOVER), u, atol=1e-15)
    msg.wrench.torque.y = math.nan
    with pytest.raises(Rejected) as exc:
        wrench_to_hover_inputs(msg, HOVER)
    assert exc.value.reason == "non_finite"


def test_diagnostic_status_renders_values():
    status = diagnostic_status("reach_ca avoider", "ego", DiagnosticStatus.WARN, "slack in use",
                               {"solve_time_ms": 3.14159265, "tracks": 2, "unsafe": True,
                                "dropped": ["a", "b"], "margin_m": np.float64(-0.25)})
    assert status.level == DiagnosticStatus.WARN and status.hardware_id == "ego"
    assert {kv.key: kv.value for kv in status.values} == {
        "solve_time_ms": "3.14159", "tracks": "2", "unsafe": "true", "dropped": "[a, b]", "margin_m": "-0.25"}
    assert diagnostic_status("n", "h", 2, "m", {}).level == DiagnosticStatus.ERROR
    with pytest.raises(InvalidInput):
        diagnostic_status("n", "h", 7, "m", {})


def test_outline_markers():
    square = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 0, 1]], dtype=float)
    out = outline_markers([("ego", 0, square, (0.0, 0.5, 1.0, 0.8)), ("intruder_1", 3, square[:2], (1, 0, 0, 1))],
                          WORLD, 12.0)
    first, ego, intruder = out.markers
    assert first.action == Marker.DELETEALL
    assert (ego.ns, ego.id, ego.type, ego.action) == ("ego", 0, Marker.LINE_STRIP, Marker.ADD)
    assert ego.header.frame_id == WORLD and stamp_to_seconds(ego.header.stamp) == 12.0
    assert [(p.x, p.y, p.z) for p in ego.points] == [tuple(r) for r in square]
    assert (ego.color.b, ego.color.a, ego.pose.orientation.w) == (1.0, pytest.approx(0.8), 1.0)
    assert ego.scale.x > 0 and len(intruder.points) == 2
    with pytest.raises(InvalidInput):
        outline_markers([("ego", 0, np.full((3, 3), math.nan), (1, 1, 1, 1))], WORLD, 12.0)
