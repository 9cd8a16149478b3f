"""The avoider's /diagnostics statuses (docs/ros.md, "Diagnostics (avoider)").

`AvoiderDiagnostics` builds, for one `AvoiderNode`, the DiagnosticStatus messages the node
publishes in one DiagnosticArray per plan: the tube status (`<node>: control-set tube`, its level,
message and the numbers behind them), one status per track with its graded alert (`alert: <track>
(<node>)`) and the input publishers' status (`<node>: input publishers`, WARN when a topic has
not the expected number of publishers). It reads the node's configuration, counters and core; the
node publishes what it returns.
"""

from __future__ import annotations

import math

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus

from reach_ca.core.online.receding import Plan
from reach_ca.interface.convert import diagnostic_status

__all__ = ["AvoiderDiagnostics", "TUBE_STATUS", "INPUTS_STATUS", "status_text"]

# The names of the statuses on /diagnostics, after "<node name>: ".
TUBE_STATUS = "control-set tube"
INPUTS_STATUS = "input publishers"

LEVEL = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN, "ERROR": DiagnosticStatus.ERROR}
_ALERT_LEVEL = {"none": DiagnosticStatus.OK, "preventive": DiagnosticStatus.OK, "corrective": DiagnosticStatus.WARN,
                "warning": DiagnosticStatus.ERROR}


def status_text(plan: Plan, published: bool) -> str:
    """The tube status's `status` value: what went out (or why nothing did)."""
    if plan.tube is None:
        return "no output: waiting for valid ego odometry"
    if not published:
        return "no output: the tube had non-finite numbers"
    if plan.source == "fallback":
        return "fallback: hover-hold"
    if plan.source == "previous":
        return "previous tube, shifted"
    return "safe" if plan.check is not None and plan.check.safe else "unsafe"


class AvoiderDiagnostics:
    """The statuses of one avoider node (see the module docstring); `node` is the AvoiderNode."""

    def __init__(self, node):
        self.node = node

    @property
    def _name(self) -> str:
        return self.node.get_name()

    def tube_status(self, plan: Plan, now: float, published: bool) -> DiagnosticStatus:
        """The tube status of `plan` planned at `now` (s); ERROR when its tube was not published."""
        level = LEVEL[plan.level] if published or plan.tube is None else DiagnosticStatus.ERROR
        return diagnostic_status(f"{self._name}: {TUBE_STATUS}", self.node.config.body_frame, level,
                                 plan.message, self.tube_values(plan, now, published))

    def fault_status(self, exc: Exception, faults: int) -> DiagnosticStatus:
        """The tube status after the planner raised `exc` (the `faults`-th time)."""
        return diagnostic_status(f"{self._name}: {TUBE_STATUS}", self.node.config.body_frame,
                                 DiagnosticStatus.ERROR, f"planner fault: {type(exc).__name__}: {exc}",
                                 {"status": "planner fault", "planner faults": faults})

    def tube_values(self, plan: Plan, now: float, published: bool) -> dict:
        """The KeyValues of the tube status (an ordered dict, stable keys first)."""
        node = self.node
        with node._lock:
            rejected = {t: dict(c) for t, c in node.rejected.items()}
            stats = dict(node.stats)
            ego_stamp = node._last_ego_stamp
        values = self._plan_values(plan, published)
        values.update(solver_values(node.core))
        values.update(wind_values(plan, node.config.settings.estimate_wind))
        values.update(_track_values(plan, now))
        values.update(self._stamp_values(plan, published))
        values.update(_rejected_values(rejected))
        # read the clock here: ego_stamp may be newer than the `now` the plan started with
        values["last odometry age s"] = (node.now() - ego_stamp) if ego_stamp is not None else ""
        for key in ("odometry accepted", "odometry superseded", "tracks accepted", "commands accepted", "plans",
                    "tubes published", "planner faults"):
            values[key] = stats.get(key.replace(" ", "_"), 0)
        if node.fleet_member is not None:
            values.update(node.fleet_member.diagnostic_values(plan))
        return values

    def _plan_values(self, plan: Plan, published: bool) -> dict:
        """What the plan is: its source, times, margin, the model error and the check."""
        node = self.node
        design, check, margin = plan.design, plan.check, plan.verified_margin
        return {
            "status": status_text(plan, published),
            "level": plan.level,
            "source": plan.source,
            "tube start s": plan.start if published else "",
            "solve time ms": 1e3 * design.solve_time if design is not None else "",
            "refine time ms": 1e3 * design.refine_time if design is not None else "",
            "refinement cut": "" if design is None else (design.cut or "no"),   # why, when the budget cut it
            "update time ms": 1e3 * plan.update_time,
            "verified margin m": margin if margin is not None and math.isfinite(margin) else "",
            "objective": node.config.settings.design.objective,
            "preferred sense": plan.sense,
            "separation m": node.config.settings.design.separation,
            "input level": node.level,
            "model error m": node.model_error.value,
            "model error tolerance m": node.model_error.tolerance,
            "tube inside bound": (check.inside_bound if check is not None else ""),
            "tube containment": (check.containment if check is not None and math.isfinite(check.containment) else ""),
            "tracks used": len(plan.tracks_used),
            "tracks used ids": ", ".join(plan.tracks_used),
            "tracks dropped": len(plan.tracks_dropped),
        }

    def _stamp_values(self, plan: Plan, published: bool) -> dict:
        """Exact stamps (a float key shows 6 digits, too few for ROS time since the epoch): which
        odometry and which track messages this plan was made from, so a replay can feed the same."""
        values = {}
        if published:
            values["tube start stamp"] = f"{plan.start:.9f}"
        core = self.node.core
        if core.ego is not None:
            values["odometry stamp"] = f"{core.ego.stamp:.9f}"    # the estimate planned on (superseded ones are not)
        tracks = core.tracks          # the planner thread's own: what this plan was made from
        for it in plan.intruder_tubes:
            # the track's own stamp: one newer than the ego estimate is predicted from the ego's
            # time (offset 0), so start - offset would not name it
            track = tracks.get(it.track_id)
            values[f"track {it.track_id} stamp"] = f"{(track.stamp if track else plan.start - it.offset):.9f}"
        return values

    def input_publishers_status(self) -> DiagnosticStatus:
        """How many publishers each input topic has, and which nodes they are: WARN when a count
        differs from `expected_publishers.<topic>`. A second publisher on `intruders` may be a
        node faking tracks (or a second tracker nobody fused), on `odom` two estimators fighting;
        without DDS security the graph is the only place this shows."""
        node = self.node
        values, problems = {}, []
        for topic, sub in (("odom", node._odom_sub), ("intruders", node._intruder_sub)):
            infos = node.get_publishers_info_by_topic(sub.topic_name)
            nodes = sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos)
            expected = node.config.expected_publishers.get(topic, -1)
            values[f"{topic} publishers"] = len(infos)
            values[f"{topic} expected publishers"] = expected if expected >= 0 else "not checked"
            values[f"{topic} publisher nodes"] = ", ".join(nodes)
            if expected >= 0 and len(infos) != expected:
                problems.append(f"{sub.topic_name} has {len(infos)} publisher(s), expected {expected}"
                                + (f" ({', '.join(nodes)})" if nodes else ""))
        if problems:
            level, message = DiagnosticStatus.WARN, "; ".join(problems)
        else:
            level, message = DiagnosticStatus.OK, "every input topic has the expected publishers"
        return diagnostic_status(f"{self._name}: {INPUTS_STATUS}", node.config.body_frame, level, message, values)

    def alert_status(self, alert) -> DiagnosticStatus:
        """The status of one track's graded alert (core.alerts): OK for none and preventive, WARN
        for corrective, ERROR for warning; published in the same message as the tube status, after it."""
        values = {"alert level": alert.level, "computed level": alert.computed,
                  "time to loss of separation s": "" if alert.time_to_loss is None else alert.time_to_loss,
                  "level since s": alert.since, "track id": alert.track_id}
        # Named "alert: <track> (<node>)", not "<node>: ...", so whoever reads the node's one
        # tube status by its name's prefix keeps reading that one.
        return diagnostic_status(f"alert: {alert.track_id} ({self._name})", self.node.config.body_frame,
                                 _ALERT_LEVEL[alert.level], alert.describe(), values)


def solver_values(core) -> dict:
    """The design program's solver: the one asked for, the one that solved the last plan and, when
    Clarabel stood in for a generated solver, why ("solver fallback", '' when it did not)."""
    designer = getattr(core, "designer", None)
    return designer.solver_values() if designer is not None else {}


def _track_values(plan: Plan, now: float) -> dict:
    """Why each dropped track was dropped, and each used track's age (s) at `now`."""
    values = {f"dropped {tid}": reason for tid, reason in sorted(plan.tracks_dropped.items())}
    for it in plan.intruder_tubes:
        # the track's age now: the tube start's age plus how much older the track was than it
        values[f"track {it.track_id} age s"] = (now - plan.start) + it.offset
    return values


def _rejected_values(rejected: dict) -> dict:
    """The rejected inputs per topic, in all and by reason."""
    values = {}
    for topic in ("odom", "intruders", "cmd"):
        values[f"rejected {topic}"] = sum(rejected[topic].values())
        for reason, n in sorted(rejected[topic].items()):
            values[f"rejected {topic} {reason}"] = n
    return values


def _axes(x) -> list:
    """(3,) numbers for a KeyValue: NaN (an axis the estimate does not observe) as empty."""
    return [None if not math.isfinite(float(v)) else float(v) for v in np.asarray(x, dtype=float).reshape(-1)]


def wind_values(plan: Plan, used: bool) -> dict:
    """The disturbance the plan was made with and the wind estimate behind it (core.online.wind):
    the wind (m/s, world x, y, z) and its standard deviations, the estimator's status, the
    disturbance estimate d_hat (m/s^2, world), W's centre and its bound per world axis (the
    largest |w_i - centre_i| in W, m/s^2), and, where the plan's tube reports it, the metres the
    disturbance added to the tube (`disturbance_width_m`). `used`: the estimate_wind setting."""
    values: dict = {}
    w = plan.wind
    if w is not None:
        values.update({
            "wind estimate m/s": _axes(w.wind),
            "wind sigma m/s": _axes(np.sqrt(np.maximum(np.diag(w.wind_covariance), 0.0))),
            "wind estimator status": w.status,
            "wind estimator message": w.message,
            "wind estimator updates": w.updates,
            "wind estimate used": bool(used),
            "disturbance estimate m/s^2": _axes(w.disturbance),
            "disturbance estimate sigma m/s^2": _axes(w.sigma),
        })
    dist = plan.disturbance
    if dist is not None:
        values["disturbance centre m/s^2"] = _axes(dist.center)
        values["disturbance bound m/s^2"] = _axes(np.sqrt(np.maximum(np.diag(dist.shape), 0.0)))
    if plan.trim_note:
        values["trim note"] = plan.trim_note
    width = getattr(plan, "disturbance_width_m", None)
    if width is not None:
        values["disturbance width m"] = float(width)
    return values
