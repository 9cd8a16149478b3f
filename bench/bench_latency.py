#!/usr/bin/env python
"""(d) The avoider node's latency over DDS, from message stamps, and whether it keeps up at 10 Hz.

The installed `avoider` executable runs as a process on a private ROS domain (localhost only),
on the wall clock, with its default parameters (head_on's vehicle and bound, N = 20, dt 0.25 s).
This script plays an estimator and a tracker: it publishes the ego's odometry and one intruder
track (the head-on geometry, replayed), each stamped with the wall time at which it is sent, and
records when each tube arrives on `control_set`. The tube's header.stamp is the stamp of the
odometry it was designed from, so

    latency = (arrival time of the tube) - (its header.stamp)

is "odometry sent -> tube received": validation, prediction, the design, the independent tube
check, conversion and both DDS hops.

1. One update at a time (--updates, default 100): send, wait for the tube, repeat. Median and p95.
   Target: median <= 20 ms (docs/benchmarks.md).
2. Sustained (--sustain s, default 30) odometry and tracks at --rate Hz (default 10), sent on a
   timer whatever the avoider does. Reported: tubes published per second, the latency over the
   first and the last third (a growing backlog would show as a growing latency), how many
   estimates the avoider superseded (stale work it dropped) and whether every track message was
   accepted (nothing it still needed was lost). Target: no growing backlog.

Checks (exit 1 on failure): every tube received is finite and stamped with an odometry stamp sent;
no track message is lost. Speed targets are reported, never asserted.

Run: .venv/bin/python bench/bench_latency.py [--updates 100] [--sustain 30] [--rate 10]
         [--param directions:=fixed --param verify_samples:=1 ...]
"""

from __future__ import annotations

import argparse
import tempfile
import time

import benchlib as bl

import numpy as np



def _odometry_pair(t_scn: float, stamp: float):
    """(ego Odometry, intruder Odometry) of the head-on geometry at scenario time t_scn."""
    from reach_ca.core.tubes.tracks import Track
    from reach_ca.interface.convert import ego_to_odometry, track_to_odometry

    ego_p = np.array([-1.0 + 0.2 * t_scn, 0.5, 0.0])
    pose = np.diag([0.01**2] * 3 + [1e-4**2] * 3)
    twist = np.diag([0.005**2] * 3 + [2e-5**2] * 3)
    ego = ego_to_odometry(stamp, ego_p, [0.2, 0.0, 0.0], (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), pose, twist,
                          "map", "base_link")
    track = Track("intruder_1", stamp, [1.0 - 0.2 * t_scn, 0.0, 0.0], [-0.2, 0.0, 0.0],
                  np.diag([0.01**2] * 3 + [0.005**2] * 3))
    return ego, track_to_odometry(track, "map")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--updates", type=int, default=100, help="one-at-a-time updates (default 100)")
    ap.add_argument("--sustain", type=float, default=30.0, help="seconds of sustained input (default 30)")
    ap.add_argument("--rate", type=float, default=10.0, help="sustained odometry/track rate, Hz (default 10)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="an avoider parameter (repeatable), e.g. --param directions:=fixed")
    args = ap.parse_args()
    avoider_params = {}
    for item in args.param:
        name, sep, value = item.partition(":=")
        if not sep:
            ap.error(f"--param {item!r}: expected NAME:=VALUE")
        import yaml
        avoider_params[name] = yaml.safe_load(value)
    print(f"environment: {bl.environment()}")

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from trajectory_msgs.msg import JointTrajectory

    from reach_ca.interface.contract import INTRUDERS_QOS, ODOM_QOS, TUBE_QOS
    from reach_ca.interface.stamps import stamp_to_seconds
    from reach_ca.harness.flight import NodeProcesses, probe_node, reserved_domain, spin_until

    with reserved_domain() as domain, tempfile.TemporaryDirectory() as logs, NodeProcesses(domain, logs) as procs:
        procs.start("avoider", avoider_params)
        print(f"avoider parameters: {avoider_params or 'defaults (config/avoider.yaml)'}")
        with probe_node(domain, lambda ctx: Node("latency_bench", context=ctx)) as (node, ex):
            odom_pub = node.create_publisher(Odometry, "odom", ODOM_QOS)
            track_pub = node.create_publisher(Odometry, "intruders", INTRUDERS_QOS)
            tubes: list[tuple[float, float, JointTrajectory]] = []    # (arrival, stamp, msg)
            diags: list[dict] = []

            def now() -> float:
                return node.get_clock().now().nanoseconds * 1e-9

            def on_tube(msg):
                tubes.append((now(), stamp_to_seconds(msg.header.stamp), msg))

            def on_diag(msg):
                for st in msg.status:
                    if st.name.startswith("avoider"):
                        diags.append({kv.key: kv.value for kv in st.values})

            node.create_subscription(JointTrajectory, "control_set", on_tube, TUBE_QOS)
            node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
            sent_stamps: set = set()
            tracks_sent = 0

            def send(i: int) -> float:
                nonlocal tracks_sent
                stamp = now()
                ego, track = _odometry_pair((i % 40) * 0.1, stamp)   # the first 4 s of the encounter, looped
                track_pub.publish(track)
                odom_pub.publish(ego)
                tracks_sent += 1
                sent_stamps.add(int(round(stamp * 1e9)))
                return stamp

            spin_until(ex, lambda: odom_pub.get_subscription_count() > 0 and track_pub.get_subscription_count() > 0
                       and node.count_publishers("control_set") > 0, 60.0, "the avoider to come up",
                       check=procs.check_alive)
            t_settle = time.monotonic() + 1.0
            spin_until(ex, lambda: time.monotonic() > t_settle, 5.0, "settling")

            # -- 1. one update at a time ------------------------------------------------------
            for i in range(5):                         # warm-up, not measured
                n = len(tubes)
                send(i)
                spin_until(ex, lambda n=n: len(tubes) > n, 30.0, "a warm-up tube", check=procs.check_alive)
            lat, other = [], 0
            for i in range(args.updates):
                n = len(tubes)
                stamp = send(i)
                spin_until(ex, lambda n=n: len(tubes) > n, 30.0, "the tube", check=procs.check_alive)
                arrival, tstamp, _ = tubes[-1]
                if abs(tstamp - stamp) < 1e-6:
                    lat.append(arrival - stamp)
                else:
                    other += 1                         # a shifted previous tube or the fallback
                t_gap = time.monotonic() + 0.02
                spin_until(ex, lambda t_gap=t_gap: time.monotonic() > t_gap, 5.0, "a gap")
            med, p95 = np.median(lat) * 1e3, np.percentile(lat, 95) * 1e3
            print(f"\n1. one update at a time, one intruder, N = 20: {len(lat)} tubes designed from the odometry sent "
                  f"({other} others: previous tube or fallback)")
            print(f"   latency odometry -> tube   median {med:7.1f} ms   p95 {p95:7.1f} ms   "
                  f"min {np.min(lat) * 1e3:.1f} ms   max {np.max(lat) * 1e3:.1f} ms")
            upd = [float(d["update time ms"]) for d in diags[-args.updates:] if d.get("update time ms")]
            sol = [float(d["solve time ms"]) for d in diags[-args.updates:] if d.get("solve time ms")]
            if upd:
                print(f"   inside the avoider (its diagnostics): update median {np.median(upd):.1f} ms, "
                      f"of which solver median {np.median(sol) if sol else float('nan'):.1f} ms")
            bl.target(med <= 20.0, f"median latency {med:.1f} ms <= 20 ms")

            # -- 2. sustained -------------------------------------------------------------------
            n0, d0 = len(tubes), len(diags)
            counter = {"i": 0}

            def tick():
                send(counter["i"])
                counter["i"] += 1

            phase1_stamps = set(sent_stamps)
            timer = node.create_timer(1.0 / args.rate, tick)
            t_start = time.monotonic()
            t_end = t_start + args.sustain
            spin_until(ex, lambda: time.monotonic() > t_end, args.sustain + 30.0, "the sustained phase",
                       check=procs.check_alive)
            node.destroy_timer(timer)
            t_drain = time.monotonic() + 1.0
            spin_until(ex, lambda: time.monotonic() > t_drain, 5.0, "draining")
            window = tubes[n0:]
            phase2_stamps = sent_stamps - phase1_stamps
            sent = counter["i"]
            got = [(a, s) for a, s, _ in window]
            lat2 = np.array([a - s for a, s in got])
            thirds = np.array_split(lat2, 3) if len(lat2) >= 3 else [lat2]
            rate = len(window) / args.sustain
            last = diags[-1] if len(diags) > d0 else {}
            superseded = int(float(last.get("odometry superseded", 0) or 0))
            accepted_tracks = int(float(last.get("tracks accepted", 0) or 0))
            print(f"\n2. sustained {args.rate:g} Hz odometry + tracks for {args.sustain:g} s: {sent} odometry sent, "
                  f"{len(window)} tubes received")
            print(f"   tubes published          {rate:.2f} per s (input {args.rate:g} per s)")
            print("   latency by thirds        " + ",  ".join(f"median {np.median(t) * 1e3:.0f} ms" for t in thirds)
                  + f"   (p95 overall {np.percentile(lat2, 95) * 1e3:.0f} ms)")
            print(f"   stale estimates dropped  {superseded} in all (superseded while a design ran; counted by the "
                  f"avoider, both phases)")
            print(f"   track messages           {tracks_sent} sent, {accepted_tracks} accepted by the avoider")
            grow = len(thirds) == 3 and np.median(thirds[2]) > 2.0 * np.median(thirds[0]) + 0.05
            bl.target(not grow, "no growing backlog: the last third's latency "
                      f"({np.median(thirds[-1]) * 1e3:.0f} ms) is not growing beyond the first third's "
                      f"({np.median(thirds[0]) * 1e3:.0f} ms)")
            own = len({int(round(s_ * 1e9)) for _, s_ in got} & phase2_stamps)
            print(f"   (the avoider plans on the newest odometry whenever it is free: {own} of the {sent} estimates "
                  f"got their own tube, the others were superseded by a newer one before a design was free)")

            # -- checks -------------------------------------------------------------------------
            finite = all(np.all(np.isfinite(np.array([p.positions for p in m.points] + [p.effort for p in m.points])))
                         for _, _, m in tubes)
            bl.check(finite, f"all {len(tubes)} tubes received are finite")
            designed = sum(int(round(s * 1e9)) in sent_stamps for _, s, _ in tubes)
            bl.check(designed >= 0.9 * len(tubes), f"{designed} of {len(tubes)} tubes carry the stamp of an "
                     "odometry sent (the rest: previous tube shifted, or the fallback)")
            bl.check(accepted_tracks == tracks_sent, f"every track message was accepted ({accepted_tracks} of "
                     f"{tracks_sent}): none lost behind a design")
        codes = procs.stop()
        bl.check(codes.get("avoider") == 0, f"the avoider exited cleanly on SIGINT (code {codes.get('avoider')})")


if __name__ == "__main__":
    bl.main_guard(main)
