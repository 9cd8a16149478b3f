"""Fuzzing a running avoider over DDS (issue 4, items 1 and 6; target: "at least 10,000 fuzzed
messages into a running avoider: zero crashes, zero non-finite outputs, every rejection counted
with its reason").

Fixture: the in-process harness (`inprocess_loop`, reach_ca.nodes.harness.InProcessLoop): the real
AvoiderNode in a fresh rclpy Context on this test's private domain, on a clock the test owns (the
loop's sim and mpc are idle and taken off its executor, so that only the avoider takes the fuzz).
A `Fuzzer` node on the same executor publishes nav_msgs/Odometry on `odom` and `intruders`
through DDS exactly as an outside estimator and tracker would, and listens on `control_set`, `control_set/shape`, `~/tubes` (the markers, so that path runs too)
and `/diagnostics`.

The messages come from a seeded generator (REACH_CA_FUZZ_SEED, default below). Each one is a
valid message with zero or more mutations, and each mutation knows the reason it must trigger:
NaN / inf in every field, zero, scaled and random quaternions, asymmetric, negative-diagonal,
non-PSD, all-zero and absurdly large covariances, wrong and empty frame ids, invalid, zero,
future, duplicate and backwards stamps; "chaos" messages stack several mutations (then only
"rejected, with some reason" is known). Valid messages are mixed in, some of them extreme but
valid (huge positions and speeds, arbitrary attitudes, denormal, rank-one or near-unit-norm
inputs, tracks in range so that real designs run, stale and far-away tracks under fresh ids).

Nothing is lost to QoS: the avoider's `odom` subscription is best effort, keep last 1, so
odometry is sent one message at a time, each waited for (the avoider's counters move by one);
`intruders` is reliable, keep last 20, so tracks go in batches of 16, in order. Every message's
outcome is therefore observed: the reason the avoider counted must be the reason the message was
built to trigger (per message for odometry, per batch for tracks).

Checked: no callback or planner raised (a callback exception would propagate out of spin_once,
and `planner faults` stays 0); every control_set published is finite and decodes as a valid
tube against the published Mbar; every marker point and every numeric diagnostic value is
finite; after every valid ego odometry a control_set follows; at the end the avoider is alive
and its diagnostics' `rejected <topic> <reason>` counts equal what was sent, by reason.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from reach_ca.nodes.avoider import SHAPE_QOS  # noqa: E402
from reach_ca.nodes.convert import (  # noqa: E402
    ODOMETRY_REASONS,
    joint_trajectory_to_tube,
    multiarray_to_shape,
    stamp_to_seconds,
)

SEED = int(os.environ.get("REACH_CA_FUZZ_SEED", "20240613"))
TARGET = int(os.environ.get("REACH_CA_FUZZ_MESSAGES", "10200"))
WORLD, BODY = "map", "base_link"
NS = 1_000_000_000
ROUND = 0.1              # s of the test's clock per round (the sim's odometry period)
ODOM_PER_ROUND = 8       # sent one at a time (best effort, keep last 1 at the avoider)
BATCH = 16               # tracks per batch: fewer than the avoider's intruders depth (20)
NEAR_EVERY = 20          # every 20th round the valid tracks are in range: real designs run
NEAR_AGE = 0.8           # s: how old those tracks are when sent (one offset: its geometry is cached)
NEAR_IDS = ("intruder_1", "track_2")
MAX_FUTURE, MAX_SIGMA, QUAT_TOL = 0.1, 5.0, 0.01   # the avoider's defaults (config/avoider.yaml)
START = 500.0            # s: the test's clock when the fuzz starts
WAIT = 30.0              # s of wall time for any one thing to happen (a loaded 2-core machine)

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


# ------------------------------------------------------------------------------------ messages

def _odometry(ns: int | tuple, frame: str, child: str, p, q_wxyz, v, w, pcov, tcov) -> Odometry:
    """An Odometry from raw numbers, no checks (ns: stamp in ns, or (sec, nanosec) as sent)."""
    msg = Odometry()
    if isinstance(ns, tuple):
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(ns[0]), int(ns[1])
    else:
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), NS)
    msg.header.frame_id, msg.child_frame_id = frame, child
    pos, o = msg.pose.pose.position, msg.pose.pose.orientation
    pos.x, pos.y, pos.z = (float(x) for x in p)
    o.w, o.x, o.y, o.z = (float(x) for x in q_wxyz)
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    lin.x, lin.y, lin.z = (float(x) for x in v)
    ang.x, ang.y, ang.z = (float(x) for x in w)
    msg.pose.covariance = np.asarray(pcov, dtype=float).reshape(36)
    msg.twist.covariance = np.asarray(tcov, dtype=float).reshape(36)
    return msg


class Draft:
    """A message under construction: the fields as numpy arrays, mutated in place."""

    def __init__(self, ns, frame, child, p, q, v, w, pcov, tcov):
        self.ns, self.frame, self.child = ns, frame, child
        self.p, self.q, self.v, self.w = (np.array(x, dtype=float) for x in (p, q, v, w))
        self.pcov, self.tcov = np.array(pcov, dtype=float), np.array(tcov, dtype=float)

    def message(self) -> Odometry:
        return _odometry(self.ns, self.frame, self.child, self.p, self.q, self.v, self.w, self.pcov, self.tcov)


def _random_unit_quaternion(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _small_tilt_quaternion(rng) -> np.ndarray:
    roll, pitch, yaw = rng.normal(0.0, 0.03, 3)
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def _random_cov(rng, sigma_lin: float, sigma_ang: float, correlated: bool = True) -> np.ndarray:
    """A symmetric PSD 6x6: linear block with largest sigma <= sigma_lin, angular <= sigma_ang."""
    s = np.r_[rng.uniform(0.05, 1.0, 3) * sigma_lin, rng.uniform(0.05, 1.0, 3) * sigma_ang]
    if correlated:
        a = rng.normal(size=(6, 6))
        corr = a @ a.T + 6.0 * np.eye(6)
        d = np.sqrt(np.diag(corr))
        corr = corr / np.outer(d, d)
    else:
        corr = np.eye(6)
    c = corr * np.outer(s, s)
    return 0.5 * (c + c.T)


# ------------------------------------------------------------------------------------ mutations
# Each takes (draft, fuzz) and returns the reason it must trigger, or None when it does not apply.

def _m_non_finite(d: Draft, f: "Fuzz"):
    value = f.rng.choice([math.nan, math.inf, -math.inf])
    target = f.rng.choice(["p", "q", "v", "w", "pcov", "tcov"])
    arr = getattr(d, target)
    arr.reshape(-1)[f.rng.integers(arr.size)] = value
    return "non_finite"


def _m_quat_zero(d, f):
    d.q[:] = 0.0
    return "quaternion_norm"


def _m_quat_scaled(d, f):
    k = f.rng.choice([f.rng.uniform(0.0, 1.0 - 2 * QUAT_TOL), f.rng.uniform(1.0 + 2 * QUAT_TOL, 3.0),
                      10.0 ** f.rng.uniform(1.0, 300.0), 10.0 ** -f.rng.uniform(1.0, 300.0)])
    with np.errstate(all="ignore"):   # a chaos message may have zeroed q already
        d.q = d.q / np.linalg.norm(d.q) * k
    return "quaternion_norm"


def _m_quat_random(d, f):
    while True:
        q = f.rng.normal(size=4) * 10.0 ** f.rng.uniform(-3.0, 3.0)
        if abs(np.linalg.norm(q) - 1.0) > 2 * QUAT_TOL:
            d.q = q
            return "quaternion_norm"


def _cov_target(d, f):
    name = f.rng.choice(["pcov", "tcov"])
    return name, getattr(d, name)


def _m_cov_asymmetric(d, f):
    _, c = _cov_target(d, f)
    i, j = f.rng.choice(6, size=2, replace=False)
    scale = max(float(np.max(np.abs(c))), 1e-12)
    delta = f.rng.choice([-1.0, 1.0]) * (scale * 10.0 ** f.rng.uniform(-1.5, 3.0) if f.rng.random() < 0.9 else 1e300)
    c[i, j] += delta
    return "covariance_asymmetric"


def _m_cov_negative_diagonal(d, f):
    _, c = _cov_target(d, f)
    k = f.rng.integers(6)
    c[k, k] = -(10.0 ** f.rng.uniform(-12.0, 300.0))
    return "covariance_negative_diagonal"


def _m_cov_not_psd(d, f):
    _, c = _cov_target(d, f)
    i, j = f.rng.choice(6, size=2, replace=False)
    b = (c[i, i] + c[j, j]) * 10.0 ** f.rng.uniform(0.0, 3.0) + 1e-3 * float(np.max(np.abs(c))) + 1e-12
    c[i, j] = c[j, i] = f.rng.choice([-1.0, 1.0]) * b
    return "covariance_not_psd"


def _m_cov_zero(d, f):
    how = f.rng.integers(4)
    if how == 0:
        d.pcov[:3, :] = 0.0
        d.pcov[:, :3] = 0.0
    elif how == 1:
        d.tcov[:3, :] = 0.0
        d.tcov[:, :3] = 0.0
    elif how == 2:
        d.pcov[:] = 0.0
    else:
        d.pcov[:] = 0.0
        d.tcov[:] = 0.0
    return "covariance_zero"


def _m_cov_too_large(d, f):
    if f.rng.random() < 0.7:
        c = d.pcov if f.rng.random() < 0.5 else d.tcov
        k = f.rng.integers(3)
        c[k, k] = (MAX_SIGMA * 10.0 ** f.rng.uniform(0.01, 150.0)) ** 2
        return "covariance_too_large"
    # The whole matrix absurdly large (still symmetric PSD and finite): normalised first, so that
    # a denormal matrix scales without overflow; the linear block's largest sigma lands above 1e3.
    name = f.rng.choice(["pcov", "tcov"])
    c = getattr(d, name)
    with np.errstate(all="ignore"):
        unit = c / np.max(np.abs(c))
        big = unit * (10.0 ** f.rng.uniform(6.0, 280.0) / np.max(np.diag(unit)[:3]))
    if np.all(np.isfinite(big)):
        c[:] = big
    else:
        c[0, 0] = 1e300
    return "covariance_too_large"


BAD_FRAMES = ("", "odom", "world", "Map", "map ", " map", "map/", "/map", BODY, "\u5730\u56fe", "m" * 500)


def _m_frame_id(d, f):
    d.frame = str(f.rng.choice(BAD_FRAMES))
    return "frame_id"


def _m_child_frame_id(d, f):
    if d.child == BODY:   # the ego: anything but the body frame
        d.child = str(f.rng.choice(["", WORLD, "base_link ", "Base_link", "intruder_1", "x" * 300]))
    else:                 # a track: empty, the world frame, or the ego's body frame
        d.child = str(f.rng.choice(["", WORLD, BODY]))
    return "child_frame_id"


def _m_stamp_zero(d, f):
    d.ns = (0, 0)
    return "stamp_zero"


def _m_stamp_invalid(d, f):
    if f.rng.random() < 0.5:
        d.ns = (-int(f.rng.integers(1, 2**31)), int(f.rng.integers(0, NS)))
    else:
        d.ns = (int(f.rng.integers(0, 2**31)), int(f.rng.integers(NS, 2**32)))
    return "stamp_invalid"


def _m_stamp_future(d, f):
    if f.rng.random() < 0.1:
        d.ns = (2**31 - 1, NS - 1)
    else:
        ahead = MAX_FUTURE + 10.0 ** f.rng.uniform(-2.5, 6.0)
        d.ns = int(round((f.now + ahead) * NS))
    return "stamp_future"


def _m_stamp_backwards(d, f):
    last = f.last_ns.get(d.child)
    if last is None or last < 2:
        return None
    d.ns = int(last - f.rng.integers(1, min(last, 50 * NS)))
    return "stamp_backwards"


def _m_stamp_duplicate(d, f):
    last = f.last_ns.get(d.child)
    if last is None:
        return None
    d.ns = int(last)
    return "stamp_duplicate"


MUTATIONS = {
    "non_finite": _m_non_finite, "quat_zero": _m_quat_zero, "quat_scaled": _m_quat_scaled,
    "quat_random": _m_quat_random, "cov_asymmetric": _m_cov_asymmetric,
    "cov_negative_diagonal": _m_cov_negative_diagonal, "cov_not_psd": _m_cov_not_psd, "cov_zero": _m_cov_zero,
    "cov_too_large": _m_cov_too_large, "frame_id": _m_frame_id, "child_frame_id": _m_child_frame_id,
    "stamp_zero": _m_stamp_zero, "stamp_invalid": _m_stamp_invalid, "stamp_future": _m_stamp_future,
    "stamp_backwards": _m_stamp_backwards, "stamp_duplicate": _m_stamp_duplicate,
}
# A mutation that changes the stamp must be the last one of a chaos message (a later content
# mutation cannot undo it, and an earlier stamp is overwritten).
_STAMP_MUTATIONS = ("stamp_zero", "stamp_invalid", "stamp_future", "stamp_backwards", "stamp_duplicate")


class Fuzz:
    """The seeded generator. Knows the clock and, per source, the last stamp the avoider must
    have accepted (so that backwards and duplicate stamps can be built, and valid ones too)."""

    def __init__(self, seed: int, now: float):
        self.rng = np.random.default_rng(seed)
        self.now = now
        self.last_ns: dict[str, int] = {}
        self.ego_position = np.zeros(3)
        self.fresh = 0
        self.labels = Counter()

    # -- valid messages --------------------------------------------------------------------
    def _now_ns(self) -> int:
        return int(round(self.now * NS))

    def valid_ego(self) -> tuple[Draft, str]:
        r = self.rng
        p = r.uniform(-3.0, 3.0, 3)
        q = _small_tilt_quaternion(r)
        v, w = r.normal(0.0, 0.2, 3), r.normal(0.0, 1e-3, 3)
        pcov, tcov = _random_cov(r, 0.05, 1e-3), _random_cov(r, 0.02, 1e-4)
        label = "valid"
        u = r.random()
        if u < 0.06:
            p = r.choice([-1.0, 1.0], 3) * 10.0 ** r.uniform(3.0, 300.0, 3)
            label = "valid: huge position"
        elif u < 0.12:
            v = r.normal(size=3) * 10.0 ** r.uniform(2.0, 100.0)
            label = "valid: huge speed"
        elif u < 0.18:
            q = _random_unit_quaternion(r) * r.choice([-1.0, 1.0])
            w = r.normal(size=3) * 10.0 ** r.uniform(0.0, 6.0)
            label = "valid: any attitude, fast rates"
        elif u < 0.24:
            q = q * (1.0 + r.uniform(-0.9, 0.9) * QUAT_TOL)
            label = "valid: quaternion within tolerance"
        elif u < 0.30:
            pick = r.integers(3)
            if pick == 0:
                pcov, tcov = pcov * 1e-300, tcov * 1e-300
            elif pick == 1:
                pcov, tcov = np.diag([5e-324] * 6), np.diag([5e-324] * 6)
            else:
                a, b = r.normal(size=6) * 0.01, r.normal(size=6) * 0.01
                pcov, tcov = np.outer(a, a), np.outer(b, b)
            label = "valid: tiny, denormal or rank-one covariance"
        elif u < 0.34:
            pcov = _random_cov(r, 4.9, 1.0)
            tcov = _random_cov(r, 4.9, 1.0)
            label = "valid: largest accepted covariance"
        ns = self._now_ns()
        if ns <= self.last_ns.get(BODY, 0):
            ns = self.last_ns[BODY] + 1
        return Draft(ns, WORLD, BODY, p, q, v, w, pcov, tcov), label

    def valid_track(self, child: str, near: bool) -> tuple[Draft, str]:
        r = self.rng
        label = "valid track"
        if near:
            off = r.uniform(-4.0, 4.0, 3)
            off[2] *= 0.25
            p = self.ego_position + off
            label = "valid track in range"
        else:
            p = self.ego_position + r.choice([-1.0, 1.0], 3) * r.uniform(60.0, 1e4, 3)
        v = r.normal(0.0, 0.3, 3)
        q = np.array([1.0, 0.0, 0.0, 0.0]) if r.random() < 0.7 else _random_unit_quaternion(r)
        pcov = _random_cov(r, 0.05 if r.random() < 0.8 else 4.9, 0.0 if r.random() < 0.5 else 0.1)
        tcov = _random_cov(r, 0.02 if r.random() < 0.8 else 4.9, 0.0 if r.random() < 0.5 else 0.1)
        ns = self._now_ns()
        if near:   # older than the ego, predicted forward; stale (track_timeout 1 s) two rounds later
            ns -= int(round(NEAR_AGE * NS))
        elif r.random() < 0.15:
            ns = int(round((self.now - 10.0 ** r.uniform(0.2, 2.0)) * NS))     # stale, under a fresh id
            label = "valid track, stale"
        elif not near and r.random() < 0.15:
            ns += int(r.uniform(0.0, 0.9 * MAX_FUTURE) * NS)                    # slightly ahead, allowed
            label = "valid track, stamp ahead within max_future"
        if ns <= self.last_ns.get(child, 0):
            return None, ""
        return Draft(ns, WORLD, child, p, q, v, [0.0, 0.0, 0.0], pcov, tcov), label

    # -- cases -----------------------------------------------------------------------------
    def accept(self, d: Draft) -> None:
        """Bookkeeping of a message that must be accepted."""
        self.last_ns[d.child] = d.ns
        if d.child == BODY:
            self.ego_position = d.p.copy() if np.all(np.abs(d.p) < 1e3) else np.zeros(3)

    def mutate(self, d: Draft) -> tuple[str, str]:
        """One mutation (expected reason) or, one time in eight, chaos (expected: rejected)."""
        names = list(MUTATIONS)
        if self.rng.random() < 0.125:
            chosen = list(self.rng.choice([n for n in names if n not in _STAMP_MUTATIONS],
                                          size=self.rng.integers(2, 4), replace=False))
            if self.rng.random() < 0.5:
                chosen.append(str(self.rng.choice(_STAMP_MUTATIONS)))
            applied = [n for n in chosen if MUTATIONS[n](d, self) is not None]
            return "chaos: " + "+".join(applied), "rejected"
        while True:
            name = str(self.rng.choice(names))
            reason = MUTATIONS[name](d, self)
            if reason is not None:
                return name, reason

    def odom_case(self, valid: bool):
        d, label = self.valid_ego()
        if valid:
            self.accept(d)
            return d.message(), label, "accepted", d
        label, expect = self.mutate(d)
        return d.message(), label, expect, d

    def intruder_case(self, valid: bool, near: bool, used: set):
        if valid:
            free = [i for i in NEAR_IDS if i not in used] if near else []
            if free:
                child = str(self.rng.choice(free))
            else:
                self.fresh += 1
                child, near = f"far_{self.fresh}", False
            d, label = self.valid_track(child, near)
            if d is not None:
                used.add(child)
                self.accept(d)
                return d.message(), label, "accepted"
        child = str(self.rng.choice(list(NEAR_IDS) + ["far_0", f"far_{self.fresh}"]))
        d, _ = self.valid_track(child, near=False)
        while d is None:    # this id already has a newer stamp: build on a fresh one (mutated below)
            d, _ = self.valid_track(f"unused_{self.rng.integers(1_000_000)}", near=False)
        d.child = child
        label, expect = self.mutate(d)
        return d.message(), label, expect


# ------------------------------------------------------------------------------------ the probe

def _finite_numbers(values: dict) -> list[str]:
    """The diagnostic KeyValues that render a non-finite number."""
    bad = []
    for k, v in values.items():
        if v.strip().lower() in ("nan", "inf", "-inf", "+inf", "+nan", "-nan"):
            bad.append(f"{k} = {v}")
    return bad


class Fuzzer(Node):
    """Publishes the fuzz; checks every control_set, marker and diagnostic the avoider sends."""

    def __init__(self, hover_thrust: float, **kwargs):
        super().__init__("fuzzer", **kwargs)
        self.hover = hover_thrust
        self.odom_pub = self.create_publisher(Odometry, "odom", RELIABLE)
        self.intruder_pub = self.create_publisher(Odometry, "intruders", RELIABLE)
        self.shape = None
        self.tubes = 0
        self.tube_stamps: list[float] = []
        self.bad_tubes: list[str] = []
        self.markers = 0
        self.bad_markers = 0
        self.diagnostics: list[dict] = []
        self.bad_diagnostics: list[str] = []
        tube_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(Float64MultiArray, "control_set/shape", self._on_shape, SHAPE_QOS)
        self.create_subscription(JointTrajectory, "control_set", self._on_tube, tube_qos)
        self.create_subscription(MarkerArray, "/avoider/tubes", self._on_markers, RELIABLE)
        self.create_subscription(DiagnosticArray, "/diagnostics",
                                 self._on_diagnostics, QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE))

    def _on_shape(self, msg):
        self.shape = multiarray_to_shape(msg)

    def _on_tube(self, msg: JointTrajectory):
        self.tubes += 1
        self.tube_stamps.append(stamp_to_seconds(msg.header.stamp))
        numbers = [x for p in msg.points for x in list(p.positions) + list(p.effort)]
        if not numbers or not np.all(np.isfinite(numbers)):
            self.bad_tubes.append(f"non-finite control_set stamped {self.tube_stamps[-1]}")
            return
        try:
            joint_trajectory_to_tube(msg, self.shape, self.hover)
        except Exception as exc:  # noqa: BLE001 - recorded, asserted by the test
            self.bad_tubes.append(f"control_set stamped {self.tube_stamps[-1]} does not decode: {exc}")

    def _on_markers(self, msg: MarkerArray):
        self.markers += 1
        pts = [c for m in msg.markers for p in m.points for c in (p.x, p.y, p.z)]
        if pts and not np.all(np.isfinite(pts)):
            self.bad_markers += 1

    def _on_diagnostics(self, msg: DiagnosticArray):
        for st in msg.status:
            if not st.name.startswith("avoider"):
                continue
            values = {kv.key: kv.value for kv in st.values}
            self.diagnostics.append({"level": st.level[0] if isinstance(st.level, bytes) else int(st.level),
                                     "message": st.message, "values": values})
            self.bad_diagnostics += _finite_numbers(values)


# ------------------------------------------------------------------------------------ the test

def _counters(av, topic: str) -> Counter:
    with av._lock:
        c = Counter({k: v for k, v in av.rejected[topic].items() if v})
        c["accepted"] = av.stats["odometry_accepted" if topic == "odom" else "tracks_accepted"]
    return c


def _processed(c: Counter) -> int:
    return sum(c.values())


def test_ten_thousand_fuzzed_messages_into_a_running_avoider(inprocess_loop, scenario_path, record_property):
    t_wall = time.monotonic()
    loop = inprocess_loop(scenario_path("head_on"), timeout=WAIT)
    av = loop.avoider
    for idle in (loop.sim, loop.mpc):     # idle here; spun, the mpc would validate every odometry too
        loop.executor.remove_node(idle)
    fz = loop.add_node(Fuzzer(av.hover_thrust, context=loop.context))
    loop.spin_until(lambda: fz.odom_pub.get_subscription_count() >= 2 and fz.intruder_pub.get_subscription_count() >= 1
                    and fz.shape is not None and av.count_subscribers("/avoider/tubes") >= 1,
                    "the fuzzer and the avoider to match")
    loop.set_time(START)        # late enough that stale stamps (up to 100 s old) stay positive
    fuzz = Fuzz(SEED, loop.now)
    sent = {"odom": 0, "intruders": 0}
    expected = {"odom": Counter(), "intruders": Counter()}      # reason -> count, plus "accepted"
    by_label: Counter = Counter()
    mismatches: list[str] = []
    valid_odom = followed = 0
    sources: Counter = Counter()       # what the plans on the valid odometry published
    rnd = 0

    def wait_processed(topic: str, before: Counter, n: int) -> Counter:
        loop.spin_until(lambda: _processed(_counters(av, topic)) >= _processed(before) + n,
                        f"the avoider to take {n} {topic} message(s) (sent {sent[topic]})")
        return _counters(av, topic) - before

    phase = Counter()
    while sent["odom"] + sent["intruders"] < TARGET:
        rnd += 1
        t_phase = time.monotonic()
        loop.set_time(loop.now + ROUND)
        fuzz.now = loop.now
        near = rnd % NEAR_EVERY == 0
        # Tracks: one batch, in order (reliable), about a quarter of them valid.
        before = _counters(av, "intruders")
        batch, known, chaos, used = [], Counter(), 0, set()
        for _ in range(BATCH):
            msg, label, expect = fuzz.intruder_case(fuzz.rng.random() < 0.25, near, used)
            batch.append(msg)
            by_label[label.split(":")[0] if label.startswith("chaos") else label] += 1
            if expect == "rejected":
                chaos += 1
            else:
                known[expect] += 1
        for msg in batch:
            fz.intruder_pub.publish(msg)
        sent["intruders"] += len(batch)
        delta = wait_processed("intruders", before, len(batch))
        missing = known - delta
        rest = delta - known
        if missing or rest["accepted"] or sum(rest.values()) != chaos or set(rest) - set(ODOMETRY_REASONS):
            mismatches.append(f"round {rnd} tracks: expected {dict(known)} + {chaos} rejected (any reason), "
                              f"the avoider counted {dict(delta)}")
        expected["intruders"] += delta if not missing else known
        phase["tracks"] += time.monotonic() - t_phase
        t_phase = time.monotonic()
        # Odometry: one at a time (best effort, keep last 1), at most one valid per round.
        # Mostly last (its plan then runs alone); one time in four among the invalid ones, so
        # that messages also arrive while a design is running.
        valid_at = -1 if fuzz.rng.random() < 0.3 else \
            ODOM_PER_ROUND - 1 if fuzz.rng.random() < 0.75 else int(fuzz.rng.integers(ODOM_PER_ROUND))
        stamp = None
        for k in range(ODOM_PER_ROUND):
            msg, label, expect, draft = fuzz.odom_case(k == valid_at)
            by_label[label.split(":")[0] if label.startswith("chaos") else label] += 1
            before = _counters(av, "odom")
            fz.odom_pub.publish(msg)
            sent["odom"] += 1
            delta = wait_processed("odom", before, 1)
            (got,) = delta.elements()
            ok = got == expect or (expect == "rejected" and got in ODOMETRY_REASONS)
            if not ok:
                mismatches.append(f"round {rnd} odom {label!r}: expected {expect}, the avoider counted {got}")
            expected["odom"][got] += 1
            if k == valid_at:
                stamp = draft.ns / NS
        phase["odom"] += time.monotonic() - t_phase
        t_phase = time.monotonic()
        if stamp is not None:
            # A control_set follows every valid ego odometry (one plan per round: the planner
            # is waited for, so designs never pile up behind the fuzz).
            valid_odom += 1
            faults = av.stats["planner_faults"]
            loop.spin_until(lambda: (av.last_input_stamp is not None and abs(av.last_input_stamp - stamp) < 1e-9)
                            or av.stats["planner_faults"] > faults, f"a plan on the valid odometry stamped {stamp}")
            assert av.stats["planner_faults"] == faults, (
                f"planner fault after the valid odometry of round {rnd}: {av.last_diagnostics.message}")
            plans = av.stats["plans"]
            loop.spin_until(lambda: fz.tubes >= av.stats["tubes_published"] and fz.diagnostics
                            and int(fz.diagnostics[-1]["values"].get("plans", -1)) >= plans,
                            "the plan's tube and diagnostics to arrive")
            values = fz.diagnostics[-1]["values"]
            sources[values.get("source", "?")] += 1
            followed += int(values.get("tube start s", "") != "" and not values["status"].startswith("no output"))
        phase["plan"] += time.monotonic() - t_phase

    # The end: the node is alive, plans on a last valid odometry, and its diagnostics add up.
    fuzz.now = loop.now + ROUND
    loop.set_time(fuzz.now)
    msg, _, _, draft = fuzz.odom_case(True)
    before = _counters(av, "odom")
    fz.odom_pub.publish(msg)
    assert wait_processed("odom", before, 1) == Counter(accepted=1)
    expected["odom"]["accepted"] += 1
    loop.spin_until(lambda: av.last_input_stamp is not None and abs(av.last_input_stamp - draft.ns / NS) < 1e-9,
                    "the final plan")
    plans = av.stats["plans"]
    loop.spin_until(lambda: fz.diagnostics and fz.diagnostics[-1]["values"].get("plans") == str(plans)
                    and fz.tubes >= av.stats["tubes_published"], "the final diagnostics")
    wall = time.monotonic() - t_wall
    values = fz.diagnostics[-1]["values"]
    total = sent["odom"] + sent["intruders"] + 1
    counted = {t: {k[len(f"rejected {t} "):]: int(v) for k, v in values.items() if k.startswith(f"rejected {t} ")}
               for t in ("odom", "intruders")}

    summary = (f"fuzz seed {SEED}: {total} messages delivered ({sent['odom'] + 1} odom, {sent['intruders']} "
               f"intruders) in {rnd} rounds, {wall:.1f} s; {av.stats['plans']} plans, {fz.tubes} control_sets, "
               f"{fz.markers} marker arrays, {len(fz.diagnostics)} diagnostics; valid ego odometry {valid_odom}, "
               f"followed by a control_set {followed} (sources {dict(sources)})\n"
               f"  accepted: odom {expected['odom']['accepted']}, intruders {expected['intruders']['accepted']}\n"
               f"  rejected odom by reason (diagnostics): {dict(sorted(counted['odom'].items()))}\n"
               f"  rejected intruders by reason (diagnostics): {dict(sorted(counted['intruders'].items()))}\n"
               f"  labels: {dict(sorted(by_label.items()))}")
    summary += "\n  wall time by phase (s): " + ", ".join(f"{k} {v:.1f}" for k, v in phase.items())
    print(summary)
    record_property("fuzz_messages", total)
    record_property("fuzz_wall_s", round(wall, 1))
    record_property("fuzz_rejected_odom", counted["odom"])
    record_property("fuzz_rejected_intruders", counted["intruders"])

    assert total >= TARGET         # 10,200 by default: the target is 10,000
    assert not mismatches, f"{len(mismatches)} messages counted under another outcome than built for:\n" + \
        "\n".join(mismatches[:30])
    # Never raised, never published a non-finite number, and still working at the end.
    assert av.stats["planner_faults"] == 0 and values["planner faults"] == "0"
    assert av._planner.is_alive()
    assert not fz.bad_tubes, fz.bad_tubes[:10]
    assert fz.bad_markers == 0
    assert not fz.bad_diagnostics, fz.bad_diagnostics[:10]
    assert fz.tubes == av.stats["tubes_published"] > 0 and fz.markers > 0
    assert followed == valid_odom > 0
    assert values["status"] != "" and values["odometry accepted"] == str(expected["odom"]["accepted"])
    assert values["tracks accepted"] == str(expected["intruders"]["accepted"])
    # Every rejection is counted with its reason (one of ODOMETRY_REASONS), and the counts add up
    # to what was sent: the diagnostics' counts equal the per-message outcomes observed above.
    for topic in ("odom", "intruders"):
        want = {r: n for r, n in expected[topic].items() if r != "accepted" and n}
        assert counted[topic] == want, topic
        assert set(counted[topic]) <= set(ODOMETRY_REASONS), topic
        assert int(values[f"rejected {topic}"]) == sum(want.values())
    n_valid = expected["odom"]["accepted"] + expected["intruders"]["accepted"]
    n_rejected = sum(sum(c.values()) for c in counted.values())
    assert n_valid + n_rejected == total
    # Every reason was exercised on both topics.
    for topic in ("odom", "intruders"):
        assert set(counted[topic]) >= set(ODOMETRY_REASONS), (topic, set(ODOMETRY_REASONS) - set(counted[topic]))


ABSURD = [("pose", 1e6), ("pose", 1e100), ("pose", 1e300), ("pose", 1e307), ("pose", 1e308),
          ("twist", 1e6), ("twist", 1e300), ("twist", 1e307), ("twist", 1e308)]


def test_absurd_attitude_and_rate_covariances_are_rejected_with_their_reason(inprocess_loop, scenario_path):
    """Expected (issue 4, item 1: covariances 'absurdly large' are rejected with the reason): each
    such ego odometry is counted as `covariance_too_large`, and the planner never faults."""
    loop = inprocess_loop(scenario_path("head_on"), timeout=WAIT)
    av = loop.avoider
    fz = loop.add_node(Fuzzer(av.hover_thrust, context=loop.context))
    loop.spin_until(lambda: fz.odom_pub.get_subscription_count() >= 2, "the fuzzer and the avoider to match")
    fuzz = Fuzz(SEED, loop.now)
    outcomes = []
    for block, variance in ABSURD:
        loop.set_time(loop.now + ROUND)
        fuzz.now = loop.now
        d, _ = fuzz.valid_ego()
        d.pcov = np.diag([1e-4] * 3 + [1e-8] * 3)      # the sim's honest diagonal covariances
        d.tcov = np.diag([2.5e-5] * 3 + [4e-10] * 3)
        c = d.pcov if block == "pose" else d.tcov
        c[3, 3] = c[4, 4] = variance                    # roll and pitch, or body rates p and q
        before = _counters(av, "odom")
        faults = av.stats["planner_faults"]
        fz.odom_pub.publish(d.message())
        loop.spin_until(lambda: _processed(_counters(av, "odom")) > _processed(before), "the avoider to take it")
        (got,) = (_counters(av, "odom") - before).elements()
        if got == "accepted":
            loop.spin_until(lambda: av.stats["plans"] > 0 and (av.last_input_stamp == d.ns / NS
                                                               or av.stats["planner_faults"] > faults), "a plan")
            fuzz.accept(d)
        outcomes.append((block, variance, got, av.stats["planner_faults"] - faults))
    assert all(got == "covariance_too_large" and faults == 0 for _, _, got, faults in outcomes), \
        "(block, variance, counted as, planner faults):\n" + "\n".join(map(str, outcomes))
