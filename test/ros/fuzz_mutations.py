"""The fuzzer's message generator for test/test_fuzz_avoider.py: valid nav_msgs/Odometry drafts
(some extreme but valid), the mutations that each must trigger one rejection reason of
reach_ca.interface.convert.ODOMETRY_REASONS, and `Fuzz`, the seeded generator that knows the clock
and the last stamp accepted per source. No ROS node here: the test publishes what this builds.

Units: stamps in ns (int) or (sec, nanosec); positions m, velocities m/s, angles rad, rates
rad/s; covariances 6 x 6 over (x, y, z, roll, pitch, yaw) or their rates, in SI units squared.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from nav_msgs.msg import Odometry

WORLD, BODY = "map", "base_link"
NS = 1_000_000_000
NEAR_AGE = 0.8           # s: how old tracks in range are when sent (one offset: its geometry is cached)
NEAR_IDS = ("intruder_1", "track_2")
MAX_FUTURE, MAX_SIGMA, QUAT_TOL = 0.1, 5.0, 0.01   # the avoider's defaults (config/avoider.yaml)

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
