"""What a flight over DDS leaves: `FlightRecord` (one vehicle: the true paths, every tube and
status, the odometry and tracks) and `FleetFlight` (a fleet: the core FleetLog, that `reach-ca
fleet` writes too, so the figure and summary are the same code, the avoiders' statuses and the
commitments on the wire), and the avoiders' numbers over DDS (`avoider_stats`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.sim.fleet import FleetLog
from reach_ca.nodes.fleet_member import RULE_SEPARATOR

__all__ = ["FlightRecord", "FleetFlight", "avoider_stats", "fleet_log", "plans_of"]

_NS = 1_000_000_000


def _float(value, default=None):
    try:
        x = float(value)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


@dataclass
class FlightRecord:
    """A recorded closed-loop flight. times (T,) s of sim time; ego (T, 3), intruders (J, T, 3) m
    (true positions); tubes: [(start s, JointTrajectory)] as received; diagnostics: the avoider's
    statuses as dicts; wall_time: s from the first process start to the end of the flight."""

    scenario: str
    avoid: bool
    times: np.ndarray
    ego: np.ndarray
    intruders: np.ndarray
    ids: tuple
    tubes: list
    shape: np.ndarray | None
    diagnostics: list
    odom: dict = field(repr=False, default_factory=dict)
    tracks: dict = field(repr=False, default_factory=dict)
    wall_time: float = 0.0
    start_time: float = 0.0
    logs: dict = field(repr=False, default_factory=dict)
    exit_codes: dict = field(default_factory=dict)
    alerts: list = field(default_factory=list)      # the per-track alert statuses, as dicts

    @property
    def distance(self) -> np.ndarray:
        """(J, T) centre distance ego - intruder (m)."""
        return np.linalg.norm(self.intruders - self.ego[None], axis=2)

    @property
    def min_distance(self) -> float:
        return float(self.distance.min()) if self.distance.size else math.nan

    @property
    def closest_time(self) -> float:
        d = self.distance
        return float(self.times[np.unravel_index(np.argmin(d), d.shape)[1]]) if d.size else math.nan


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


def plans_of(diags: list, start_time: float) -> list:
    """FleetLog.plans rows (time, level, source, margin, update time s, rules) from diagnostics.
    Statuses without a tube (before the first odometry: the sim is paused until every node is
    up) are not plans of the flight; the core loop has none of them either."""
    out = []
    for _stamp, _, v in diags:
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


def fleet_log(rec, fleet, start_time: float, end: float, cooperate: bool) -> FleetLog:
    """The core FleetLog of a FleetRecorder's record, times from the flight's start, up to `end` (s, sim)."""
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
    plans = [plans_of([d for d in rec.diagnostics[v] if d[0] <= end + 1e-9], start_time) for v in ids]
    return FleetLog(times, positions, intruders, goals, plans, fleet.separation, ids, intruder_ids,
                    bool(cooperate and fleet.cooperate), fleet.goal_tolerance)
