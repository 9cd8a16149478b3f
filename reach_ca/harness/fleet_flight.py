"""A fleet flown over DDS: the installed `sim` (with `fleet_file`), and one `avoider` and one
`mpc` process per vehicle in its namespace, on a reserved domain, recorded into a core FleetLog.

The processes (reach_ca.harness.flight.NodeProcesses: always stopped and reaped):

  sim                  fleet_file FILE, publish_clock, paused until every node is up
  /VID/avoider_VID     scenario FILE#VID (the member's scenario), use_sim_time
  /VID/mpc_VID         scenario FILE#VID, use_sim_time

The node names carry the vehicle id so that the avoiders' /diagnostics statuses (one topic for
the whole fleet) say whose they are. A `FleetRecorder` in this process records the true states
(VID/truth/ego, truth/intruders), the avoiders' diagnostics (every plan: its start, level,
source, update time, rules; the diagnostics' stamp is when it was published on the sim clock)
and counts the commitments on the wire. `FleetFlight.log` is the same core.fleet.FleetLog that
`reach-ca fleet` writes, so the figure and summary are the same code.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from reach_ca.core.sim.fleet import FleetLog
from reach_ca.nodes.avoider import TUBE_STATUS
from reach_ca.interface.fleet_link import fleet_of
from reach_ca.nodes.fleet_member import RULE_SEPARATOR
from reach_ca.interface.contract import COMMITMENT_QOS
from reach_ca.interface.stamps import stamp_to_seconds
from reach_ca.harness.flight import (TOLERANT_AVOIDER, TOLERANT_MPC, NodeProcesses, _reliable, probe_node,
                                      set_remote_parameters, spin_until)

__all__ = ["FleetRecorder", "FleetFlight", "fly_fleet_processes", "avoider_stats"]

_NS = 1_000_000_000
_LEVELS = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


def _float(value, default=None):
    try:
        x = float(value)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


class FleetRecorder(Node):
    """Records the fleet's truth, the avoiders' diagnostics and the commitments on the wire."""

    def __init__(self, ids, node_name: str = "fleet_recorder", **kwargs):
        super().__init__(node_name, **kwargs)
        self.ids = tuple(ids)
        self.truth: dict[str, dict[int, np.ndarray]] = {v: {} for v in self.ids}
        self.truth_intruders: dict[int, dict[str, np.ndarray]] = {}
        self.diagnostics: dict[str, list] = {v: [] for v in self.ids}
        self.commitments = {v: 0 for v in self.ids}
        for v in self.ids:
            self.create_subscription(Odometry, f"/{v}/truth/ego", lambda m, v=v: self._on_truth(v, m), _reliable(200))
            self.create_subscription(Float64MultiArray, f"/{v}/commitment", lambda m, v=v: self._on_commitment(v),
                                     COMMITMENT_QOS)
        self.create_subscription(Odometry, "/truth/intruders", self._on_truth_intruder, _reliable(200))
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, _reliable(200))

    def _on_truth(self, vid: str, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self.truth[vid][int(msg.header.stamp.sec) * _NS + int(msg.header.stamp.nanosec)] = np.array([p.x, p.y, p.z])

    def _on_truth_intruder(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        ns = int(msg.header.stamp.sec) * _NS + int(msg.header.stamp.nanosec)
        self.truth_intruders.setdefault(ns, {})[msg.child_frame_id] = np.array([p.x, p.y, p.z])

    def _on_commitment(self, vid: str) -> None:
        self.commitments[vid] += 1

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        stamp = stamp_to_seconds(msg.header.stamp)
        for st in msg.status:
            name, _, what = st.name.partition(": ")
            # Only the tube status: the same message carries the input-publisher status and the
            # per-track alerts.
            if not name.startswith("avoider_") or what != TUBE_STATUS:
                continue
            vid = name[len("avoider_"):]
            if vid in self.diagnostics:
                self.diagnostics[vid].append((stamp, st.message, {kv.key: kv.value for kv in st.values}))

    @property
    def latest_truth_time(self) -> float:
        """The newest time every vehicle's truth has reached (s)."""
        return min((max(d) / _NS if d else -math.inf) for d in self.truth.values())


@dataclass
class FleetFlight:
    """A recorded DDS flight: `log` (core FleetLog, times from 0), the per-vehicle diagnostics
    as (publish stamp s on the sim clock, message, values), commitments seen on each vehicle's topic, wall
    time (s, start-up included), the real-time factor asked for, exit codes and log tails."""

    log: FleetLog
    diagnostics: dict
    commitments: dict
    wall_time: float
    flight_wall_time: float
    real_time_factor: float
    dt: float
    duration: float
    exit_codes: dict = field(default_factory=dict)
    logs: dict = field(default_factory=dict, repr=False)


def _plans(diags: list, start_time: float) -> list:
    """FleetLog.plans rows (time, level, source, margin, update time s, rules) from diagnostics.
    Statuses without a tube (before the first odometry: the sim is paused until every node is
    up) are not plans of the flight; the core loop has none of them either."""
    out = []
    for stamp, _, v in diags:
        start = _float(v.get("tube start s"))
        if start is None:
            continue
        t = start - start_time
        rules = tuple(r for r in v.get("rules", "").split(RULE_SEPARATOR) if r)
        out.append((t, v.get("level", "ERROR"), v.get("source", ""), _float(v.get("verified margin m")),
                    (_float(v.get("update time ms"), 0.0)) / 1e3, rules))
    return out


def avoider_stats(flight: FleetFlight) -> dict:
    """Per avoider: update time (median, p95 ms), plans, plan rate (per simulated s and per wall
    s), the plan latency (publish time minus the estimate's stamp, sim s: median, max) and the
    backlog: on-grid estimates not planned on (superseded while a design ran)."""
    out = {}
    for vid, diags in flight.diagnostics.items():
        planned = [(s, v) for s, _, v in diags if v.get("source") in ("designed", "committed", "bound")]
        ut = np.array([_float(v.get("update time ms"), 0.0) for _, v in planned])
        lat = np.array([s - _float(v.get("tube start s"), s) for s, v in planned])
        last = diags[-1][2] if diags else {}
        grid = int(round(flight.duration / flight.dt))
        n = len(planned)
        out[vid] = {
            "plans": n,
            "update_ms_median": float(np.median(ut)) if n else None,
            "update_ms_p95": float(np.percentile(ut, 95)) if n else None,
            "plan_rate_hz_sim": n / flight.duration if flight.duration else None,
            "plan_rate_hz_wall": n / flight.flight_wall_time if flight.flight_wall_time else None,
            "grid_steps": grid,
            "plan_latency_s_median": float(np.median(lat)) if n else None,
            "plan_latency_s_max": float(np.max(lat)) if n else None,
            "odometry_superseded": int(_float(last.get("odometry superseded"), 0)),
            "backlog_steps_missed": max(0, grid - n),
            "commitments_published": flight.commitments.get(vid, 0),
        }
    return out


def fly_fleet_processes(fleet_file: str, *, domain_id: int, log_dir, real_time_factor: float = 0.5,
                        duration: float | None = None, seed: int = -1, cooperate: bool = True,
                        startup_timeout: float = 180.0, flight_timeout: float | None = None,
                        avoider_params: dict | None = None, mpc_params: dict | None = None,
                        start_time: float = 1.0) -> FleetFlight:
    """Fly `fleet_file` over DDS (see the module docstring)."""
    fleet_file = str(Path(fleet_file).resolve())
    fleet = fleet_of(fleet_file)
    ids = fleet.ids
    duration = fleet.duration if duration is None else float(duration)
    # The deadline is wall time: below real time a design step lasts dt / real_time_factor of it.
    # Two steps' worth (at least TOLERANT_AVOIDER's) before a design is given up for the shifted
    # previous tube; a late design shows as plan latency and missed steps, not as a fallback.
    deadline = max(TOLERANT_AVOIDER["deadline"], 2.0 * fleet.members[0].scenario.settings.dt / real_time_factor)
    t_wall = time.monotonic()
    with NodeProcesses(domain_id, log_dir) as procs:
        procs.start("sim", {"fleet_file": fleet_file, "publish_clock": True, "paused": True,
                            "real_time_factor": float(real_time_factor), "start_time": float(start_time),
                            "seed": int(seed)})
        for vid in ids:
            member = f"{fleet_file}#{vid}"
            procs.start(f"avoider_{vid}", {"scenario": member, "use_sim_time": True, "cooperate": bool(cooperate),
                                           **TOLERANT_AVOIDER, "deadline": deadline, **(avoider_params or {})},
                        program="avoider",
                        extra_args=["-r", f"__ns:=/{vid}", "-r", f"__node:=avoider_{vid}"])
            # The mpc commands at the estimate rate, as core.fleet's pilots do (and half the CPU
            # of its default 20 Hz, times K vehicles on one machine).
            procs.start(f"mpc_{vid}", {"scenario": member, "use_sim_time": True, **TOLERANT_MPC,
                                       "rate": float(fleet.members[0].scenario.simulation.rate),
                                       **(mpc_params or {})}, program="mpc",
                        extra_args=["-r", f"__ns:=/{vid}", "-r", f"__node:=mpc_{vid}"])
        try:
            with probe_node(domain_id, lambda ctx: FleetRecorder(ids, context=ctx)) as (rec, executor):
                def ready() -> bool:
                    return all(rec.count_publishers(f"/{v}/cmd") >= 1 and rec.count_subscribers(f"/{v}/cmd") >= 1
                               and rec.count_publishers(f"/{v}/control_set") >= 1
                               and rec.count_subscribers(f"/{v}/control_set") >= 1
                               and (not cooperate or rec.count_subscribers(f"/{v}/peers/commitments") >= 1)
                               for v in ids)

                spin_until(executor, ready, startup_timeout, "every node of the fleet to come up",
                           check=procs.check_alive)
                settle = time.monotonic() + 1.0
                spin_until(executor, lambda: time.monotonic() > settle, 5.0, "settling")
                results = set_remote_parameters(rec, executor, "/sim", {"paused": False})
                if not results or not results[0].successful:
                    raise RuntimeError(f"could not unpause the sim: {results}")
                t_flight = time.monotonic()
                end = start_time + duration
                # The sim runs slower than asked when the machine cannot keep its pace: allow down
                # to a twentieth of real time before calling the flight stuck.
                timeout = flight_timeout if flight_timeout is not None else \
                    max(3.0 / real_time_factor, 20.0) * duration + 60.0
                spin_until(executor, lambda: rec.latest_truth_time >= end - 1e-9, timeout,
                           f"the flight to reach t = {duration:g} s", check=procs.check_alive)
                flight_wall = time.monotonic() - t_flight
                settle = time.monotonic() + 0.5
                spin_until(executor, lambda: time.monotonic() > settle, 5.0, "the last messages")
                log = _log(rec, fleet, start_time, end, cooperate)
                diags = {v: [d for d in rec.diagnostics[v] if d[0] <= end + 1e-9] for v in ids}
                flight = FleetFlight(log, diags, dict(rec.commitments), time.monotonic() - t_wall, flight_wall,
                                     float(real_time_factor), fleet.members[0].scenario.settings.dt, duration)
        finally:
            codes = _stop_vehicles_then_sim(procs)
    flight.exit_codes = codes
    flight.logs = {name: procs.log_tail(name, 60) for name in procs.procs}
    return flight


def _stop_vehicles_then_sim(procs: NodeProcesses, grace: float = 20.0) -> dict:
    """SIGINT to every avoider and mpc, wait, then to the sim, then NodeProcesses.stop for what
    is left (SIGTERM, SIGKILL) and the exit codes. The vehicles' nodes go first: while the sim
    runs, /clock and their peers are still there, so none tears down against vanished endpoints;
    and on a busy machine a dozen Python processes need longer than the default grace."""
    for group in ([n for n in procs.procs if n != "sim"], ["sim"]):
        for name in group:
            proc = procs.procs.get(name)
            if proc is not None and proc.poll() is None:
                try:
                    proc.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace
        for name in group:
            proc = procs.procs.get(name)
            if proc is not None:
                try:
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
    return procs.stop(grace=5.0, term_grace=5.0)


def _log(rec: FleetRecorder, fleet, start_time: float, end: float, cooperate: bool) -> FleetLog:
    ids = fleet.ids
    intruder_ids = tuple(t.track_id for t in fleet.intruders)
    stamps = set.intersection(*(set(rec.truth[v]) for v in ids))
    if intruder_ids:
        stamps &= {s for s, d in rec.truth_intruders.items() if all(i in d for i in intruder_ids)}
    stamps = sorted(s for s in stamps if s <= end * _NS + 1)
    times = np.array([s / _NS for s in stamps]) - start_time
    positions = np.array([[rec.truth[v][s] for s in stamps] for v in ids]).reshape(len(ids), -1, 3)
    intruders = np.array([[rec.truth_intruders[s][i] for s in stamps] for i in intruder_ids]).reshape(
        len(intruder_ids), len(stamps), 3)
    goals = np.array([m.scenario.goal for m in fleet.members])
    plans = [_plans([d for d in rec.diagnostics[v] if d[0] <= end + 1e-9], start_time) for v in ids]
    return FleetLog(times, positions, intruders, goals, plans, fleet.separation, ids, intruder_ids,
                    bool(cooperate and fleet.cooperate), fleet.goal_tolerance)
