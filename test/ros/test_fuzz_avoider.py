"""Fuzzing a running avoider over DDS (docs/faults.md, "Bad input"; target: "at least 10,000 fuzzed
messages into a running avoider: zero crashes, zero non-finite outputs, every rejection counted
with its reason").

Fixture: the in-process harness (`inprocess_loop`, reach_ca.harness.flight.InProcessLoop): the real
AvoiderNode in a fresh rclpy Context on this test's private domain, on a clock the test owns (the
loop's sim and mpc are idle and taken off its executor, so that only the avoider takes the fuzz).
A `Fuzzer` node on the same executor publishes nav_msgs/Odometry on `odom` and `intruders`
through DDS exactly as an outside estimator and tracker would, and listens on `control_set`,
`control_set/shape`, `~/tubes` (the markers, so that path runs too) and `/diagnostics`.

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

import os
import time
from collections import Counter

import numpy as np
import pytest

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from reach_ca.interface.contract import SHAPE_QOS
from reach_ca.interface.convert import (
    joint_trajectory_to_tube,
    multiarray_to_shape,
)
from reach_ca.interface.stamps import stamp_to_seconds
from reach_ca.interface.validation import ODOMETRY_REASONS

from fuzz_mutations import NS, Fuzz

pytestmark = pytest.mark.dds  # talks over DDS: nodes in processes or in this one

SEED = int(os.environ.get("REACH_CA_FUZZ_SEED", "20240613"))
TARGET = int(os.environ.get("REACH_CA_FUZZ_MESSAGES", "10200"))
ROUND = 0.1              # s of the test's clock per round (the sim's odometry period)
ODOM_PER_ROUND = 8       # sent one at a time (best effort, keep last 1 at the avoider)
BATCH = 16               # tracks per batch: fewer than the avoider's intruders depth (20)
NEAR_EVERY = 20          # every 20th round the valid tracks are in range: real designs run
START = 500.0            # s: the test's clock when the fuzz starts
WAIT = 30.0              # s of wall time for any one thing to happen (a loaded 2-core machine)

RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)

# Every reason a message can be mutated into; no_clock is the receiver's clock, not the message.
MUTABLE_REASONS = set(ODOMETRY_REASONS) - {"no_clock"}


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
            if st.name != "avoider: control-set tube":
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
            loop.spin_until(lambda stamp=stamp, faults=faults: (av.last_input_stamp is not None
                                                                and abs(av.last_input_stamp - stamp) < 1e-9)
                            or av.stats["planner_faults"] > faults, f"a plan on the valid odometry stamped {stamp}")
            assert av.stats["planner_faults"] == faults, (
                f"planner fault after the valid odometry of round {rnd}: {av.last_diagnostics.message}")
            plans = av.stats["plans"]
            loop.spin_until(lambda plans=plans: fz.tubes >= av.stats["tubes_published"] and fz.diagnostics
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
        assert set(counted[topic]) >= MUTABLE_REASONS, (topic, MUTABLE_REASONS - set(counted[topic]))


ABSURD = [("pose", 1e6), ("pose", 1e100), ("pose", 1e300), ("pose", 1e307), ("pose", 1e308),
          ("twist", 1e6), ("twist", 1e300), ("twist", 1e307), ("twist", 1e308)]


def test_absurd_attitude_and_rate_covariances_are_rejected_with_their_reason(inprocess_loop, scenario_path):
    """Expected (docs/faults.md: covariances 'absurdly large' are rejected with the reason): each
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
        loop.spin_until(lambda before=before: _processed(_counters(av, "odom")) > _processed(before),
                        "the avoider to take it")
        (got,) = (_counters(av, "odom") - before).elements()
        if got == "accepted":
            loop.spin_until(lambda d=d, faults=faults: av.stats["plans"] > 0 and (
                av.last_input_stamp == d.ns / NS or av.stats["planner_faults"] > faults), "a plan")
            fuzz.accept(d)
        outcomes.append((block, variance, got, av.stats["planner_faults"] - faults))
    assert all(got == "covariance_too_large" and faults == 0 for _, _, got, faults in outcomes), \
        "(block, variance, counted as, planner faults):\n" + "\n".join(map(str, outcomes))
