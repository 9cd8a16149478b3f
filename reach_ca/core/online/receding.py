"""The avoider's loop without ROS: estimates in, a checked control-set tube out (docs/math.md section 9).

`RecedingHorizonAvoider` is what the `avoider` node (and the campaign's closed loop) calls. It
keeps the latest ego estimate and tracks, and on every `plan(now)`:

1. with no ego estimate yet, plans nothing (nothing permissive is ever published blind);
2. with an ego estimate older than `odom_timeout`, plans the declared fallback (ERROR);
3. drops tracks older than `track_timeout`, saying which and why;
4. predicts each remaining track to the ego's time (tubes grow with the track's age);
5. designs the sets for the horizon starting at the ego's stamp, within its budget
   (`max_solves`, and `deadline` of wall time where one is set, as the node does). With
   directions 'refine' it starts from the separating directions the previous plan's tube check
   found for that tube at the program's row times, shifted by the elapsed steps: the check's
   search is the direction step of docs/math.md section 7's alternation, so each update is one solve
   and one search. After a design that could not meet its rows, or when the check does not sample
   every row time, the designer searches against the previous tube first instead;
6. when the solver fails or overruns, flies the previous tube shifted by the elapsed steps while
   enough of it is left (WARN), then the fallback (ERROR);
7. checks every tube before it is returned, independently of the solver: finite, inside Ubar, and
   the verifier's margin against every intruder; an unsafe design is returned flagged (ERROR),
   with its worst margin, the intruder and time that bind.

Static constraints (core.static, the constructor's `statics`, world frame) are rows of every
design and part of every tube check, like the intruders; with no intruder in range the full bound
is checked against them. Every plan carries graded alerts per track (core.alerts): the full-bound tube checked
against the tracks' tubes and the designed tube's check give the raw levels, hysteresis and
persistence (AvoiderSettings.alerts) the ones shown.

The fallback is hover-hold: nominal hover inputs (dF = 0, zero torque) with the smallest set
(alpha = 0), i.e. the downstream controller is told to fly exactly hover thrust, level. At the
attitude level that is hover thrust and a level attitude (drag brakes the vehicle), at the
acceleration level zero acceleration (the same).

Input levels (core.levels). Built with `for_vehicle`, the avoider maps every ego estimate into
the state of the vehicle's input level in its design frame (the heading frame at the estimate's
yaw, or the world for the acceleration level), rotates the tracks into that frame, and designs
with the level's model and bound; the attitude level's are linearised about the trim of the
current airspeed along the heading rounded to `trim_resolution` (one designer per trim point, the
16 most recent kept). Plans carry the frame's yaw, so their tubes can be drawn in the world.

Disturbance and wind. Every plan's ego tube carries the acceleration disturbance W (world axes;
the vehicle file's until `set_disturbance`) with the ancillary feedback of DesignSettings.feedback
(docs/math.md section 15). `record_command` takes the inputs flown; every `update_ego` updates the
wind estimator (core.online.wind, section 16), whose W each plan then uses, holding airspeed
against its wind. Plans carry W, the wind, the metres W adds and the feedback their flyer applies.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from reach_ca.core.base.errors import InvalidInput, ReachCaError
from reach_ca.core.design.designer import ControlSetDesigner
from reach_ca.core.design.feedback import frame_disturbance
from reach_ca.core.design.static import NO_STATICS, StaticConstraints, verify_static
from reach_ca.core.design.verify import Verification, verify_many
from reach_ca.core.dynamics.disturbance import Disturbance
from reach_ca.core.dynamics.levels import (bias_index, control_bound, frame_yaw, level_model, level_state,
                                           rotate_track, trim_point)
from reach_ca.core.dynamics.models import LinearModel, Vehicle
from reach_ca.core.online.alerts import AlertFilter, assess, full_bound_check, full_bound_report
from reach_ca.core.online.ancillary import feedback_of_plan
from reach_ca.core.online.disturbance_inputs import DisturbanceInputs
from reach_ca.core.online.wind import WindEstimator, trim_within
# The plan's values live in core.online.plan; they are named here too, where callers look for them.
from reach_ca.core.online.plan import (CHECK_EXACT_BELOW, LEVELS, SOURCES, AvoiderSettings, Plan, TubeCheck,
                                       drop_stale, dropped_note, row_directions, static_note, with_time)
from reach_ca.core.online.sense import SenseKeeper
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.tubes.intruder import IntruderTube, PredictionSettings, confidence_scale, predict
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.tubes.tracks import EgoEstimate, Track

__all__ = ["AvoiderSettings", "Plan", "TubeCheck", "RecedingHorizonAvoider", "LEVELS", "SOURCES"]


class RecedingHorizonAvoider(DisturbanceInputs):
    """See the module docstring. `model` and `ubar`: a fixed linear model whose state is the
    estimate's hover coordinates (the torque level at yaw 0); `for_vehicle` follows a vehicle's
    input level instead. `statics`: the geofence, altitude limits and obstacles (world frame,
    core.static), rows of every design and part of every tube check. DisturbanceInputs
    (core.online.disturbance_inputs) gives `record_command` and `set_disturbance`."""

    def __init__(self, model: LinearModel, ubar: Ellipsoid, settings: AvoiderSettings,
                 vehicle: Vehicle | None = None, bound: tuple | None = None,
                 statics: StaticConstraints = NO_STATICS):
        if not isinstance(statics, StaticConstraints):
            raise InvalidInput(f"statics: expected core.static.StaticConstraints (NO_STATICS for none), "
                               f"got {type(statics).__name__}")
        self.settings = settings
        self.statics = statics
        self.vehicle, self.bound = vehicle, bound
        self._points: dict = {}
        self.retrim_reason = ""
        self._use(model, ubar)
        self.designer.program(1)  # the common case is built before the first odometry arrives
        torque = vehicle is None or vehicle.input_level == "torque"
        self.prediction = PredictionSettings(confidence=settings.confidence, hover_model=model if torque else None,
                                             control_bound=ubar if torque else None, nodes=settings.design.nodes)
        self.ego: EgoEstimate | None = None
        self.tracks: dict[str, Track] = {}
        self.last: Plan | None = None
        self._last_design: tuple | None = None      # (start, track ids, Design, directions for the next design)
        self._last_flown: Plan | None = None        # the newest designed tube (the one flown), UNSAFE too
        self.alert_filter = AlertFilter(settings.alerts)
        # W (world frame) of the next plan; the in-flight estimate of it (core.online.wind)
        self.disturbance = Disturbance.none() if vehicle is None else vehicle.disturbance
        self.wind = None if vehicle is None else WindEstimator(vehicle, settings.wind)
        self.sense = SenseKeeper()      # the goal (sense.set_goal) and the preferred sense (objective 'progress')

    @classmethod
    def for_vehicle(cls, vehicle: Vehicle, center, semi_axes, settings: AvoiderSettings,
                    trim_velocity=(0.0, 0.0, 0.0), statics: StaticConstraints = NO_STATICS
                    ) -> "RecedingHorizonAvoider":
        """The avoider of `vehicle` at its input level, with the bound (center, semi_axes) in the
        level's units (see core.levels.control_bound); built at `trim_velocity` (m/s, design frame)."""
        tv = np.asarray(trim_velocity, dtype=float)
        if vehicle.input_level == "attitude":
            tv = trim_point(tv[0], settings.trim_resolution)
        return cls(level_model(vehicle, tv), control_bound(vehicle, center, semi_axes, tv), settings, vehicle,
                   (tuple(center), tuple(semi_axes)), statics)

    def _use(self, model: LinearModel, ubar: Ellipsoid) -> None:
        """Make (model, ubar) the operating point of the next design (its designer cached)."""
        key = model, tuple(np.round(ubar.center, 12))
        if key not in self._points:
            if len(self._points) >= 16:
                self._points.pop(next(iter(self._points)))
            self._points[key] = ControlSetDesigner(model, ubar, self.settings.design, self._families())
        self.model, self.ubar, self.designer = model, ubar, self._points[key]
        self._kappa2 = confidence_scale(self.settings.confidence, model.n - (bias_index(model) is not None)) ** 2

    def operating_point(self, ego: EgoEstimate, settings: AvoiderSettings | None = None
                        ) -> tuple[np.ndarray, np.ndarray, float]:
        """The ego's level state, covariance and the design frame's yaw; switches the operating
        point to this estimate's trim (InvalidInput when the bound leaves the vehicle's envelope)."""
        if self.vehicle is None:
            return ego.state, ego.covariance, 0.0
        psi = frame_yaw(self.vehicle, ego.yaw)
        s = self.settings if settings is None else settings
        if self.vehicle.input_level == "attitude":
            # The trim holds the airspeed along the heading against the estimated wind, and its
            # cross-heading part (core.online.wind.airspeed_trim): lateral and vertical
            # manoeuvres would otherwise move the operating point on every update of an
            # avoidance, and the tilt they add is small next to the cruise tilt.
            wind = self.wind.air_wind() if s.estimate_wind else np.zeros(3)
            tv, self.trim_note = trim_within(self.vehicle, self.bound, ego.state[3:6], wind, psi, s.trim_resolution)
            model = level_model(self.vehicle, tv)
            if model is not self.model:
                self._use(model, control_bound(self.vehicle, *self.bound, tv))
        elif self.vehicle.input_level == "acceleration" and s.estimate_wind:
            self.follow_wind()      # the bound's centre holds its cruise against the disturbance
        x, cov = level_state(self.vehicle, self.model, ego.state, ego.covariance, ego.yaw)
        return x, cov, psi

    def retrim(self, center, why: str = "") -> None:
        """Centre the control bound on `center` (the level's units: the input that holds the
        velocity the vehicle now wants, e.g. zero to stop at its goal) from the next plan on;
        `why` says what for (named in a cooperating plan's rules). A cooperating avoider renews
        its commitment then (core.cooperation): the sets committed about the old centre need not
        fit in the moved bound."""
        center = np.asarray(center, dtype=float)
        if center.shape != self.ubar.center.shape or not np.all(np.isfinite(center)):
            raise InvalidInput(f"retrim: expected a finite centre of {self.ubar.dim} inputs, got {center}")
        self.retrim_reason = str(why)
        self._use(self.model, Ellipsoid(center + self.wind_offset, self.ubar.shape))

    # -- inputs ----------------------------------------------------------------------------
    def update_ego(self, estimate: EgoEstimate) -> None:
        """The newest ego estimate; it also updates the wind estimator (with the inputs flown)."""
        self.ego = estimate
        self.update_wind(estimate)

    def update_track(self, track: Track) -> None:
        self.tracks[track.track_id] = track

    # -- the loop ----------------------------------------------------------------------------
    def plan(self, now: float) -> Plan:
        """Plan at time `now` (s, the same clock as the stamps). Never raises for bad numbers in
        a design: failures become WARN/ERROR plans (see the module docstring).

        `self.settings` is read once, here: the node swaps it from another thread, and one plan
        must not mix the old and the new values, so a change takes effect at the next plan."""
        t0 = time.perf_counter()
        settings = self.settings
        self.before_plan(settings)
        plan = self._plan(now, settings)
        widths = self.disturbance_widths() if plan.ego_tube is not None else (None, None)
        fb = plan.feedback or feedback_of_plan(plan, self.ubar, self.designer.beta)   # what the flyer applies
        plan = replace(plan, alerts=self._alerts(plan, now, settings), disturbance_width_m=widths[0],
                       disturbance_width_open_loop_m=widths[1], feedback=fb, **self.disturbance_of_plan())
        plan = with_time(plan, time.perf_counter() - t0, settings)
        if plan.tube is not None:
            self.last = plan
            if plan.source in ("designed", "bound"):
                self._last_flown = plan
        return plan

    def _plan(self, now: float, s: AvoiderSettings) -> Plan:
        if self.ego is None:
            return Plan(now, None, "fallback", "ERROR", "no valid ego odometry yet: publishing nothing")
        age = now - self.ego.stamp
        if age > s.odom_timeout:
            return self._fallback(s, now, f"ego odometry is {age:.2f} s old (odom_timeout {s.odom_timeout} s)")
        start = self.ego.stamp
        dropped = drop_stale(self.tracks, s, now)
        try:
            x, cov, psi = self.operating_point(self.ego, s)
            ego_initial = Ellipsoid(x, self._kappa2 * cov)
        except ReachCaError as exc:
            return self._fallback(s, now, f"ego estimate unusable ({exc})", dropped)
        try:   # this plan's W in the design frame, and its feedback (refused when beta_k >= 1)
            self.designer.use_disturbance(frame_disturbance(self.model, self.ubar.shape, self.disturbance, psi,
                                                            s.design.feedback))
        except ReachCaError as exc:
            return self._fallback(s, now, f"the disturbance cannot be carried ({exc})", dropped)
        active = self.sense.watch(self._in_range(s, start, dropped))     # none in range: the sense resets
        if not active:
            return self._bound_plan(s, now, start, ego_initial, dropped, psi)
        return self._designed_plan(s, now, start, ego_initial, active, dropped, psi)

    def _bound_plan(self, s: AvoiderSettings, now: float, start: float, ego_initial: Ellipsoid, dropped: dict,
                    psi: float) -> Plan:
        """No intruder in range: the full bound, checked against the static constraints (and the
        sets designed against them alone when the full bound leaves one)."""
        tube = self.designer.bound_tube()
        statics = self.statics.in_frame(psi)
        check = self.check(tube, ego_initial, [], settings=s, statics=statics)
        if statics and check.finite and check.inside_bound and not check.safe:
            return self._static_plan(s, now, start, ego_initial, statics, dropped, psi)
        level, msg = ("OK", "no intruder in range: the full control bound") if check.safe else \
            ("ERROR", "the control bound itself failed the tube check" + static_note(check))
        return self._settle(s, now, ego_initial, Plan(
            start, tube, "bound", level, dropped_note(msg, dropped), check, (), dropped,
            ego_tube=self._ego_tube(s, ego_initial, tube), yaw=psi))

    def _designed_plan(self, s: AvoiderSettings, now: float, start: float, ego_initial: Ellipsoid, active: list,
                       dropped: dict, psi: float) -> Plan:
        """Design the sets against the `active` tracks (and the static constraints), then check them."""
        try:
            intruders = self._predictions(s, start, psi, active)
            self._prepare(s, start)
            directions, searched = self._warm_directions(s, start, active)
            # Directions the check searched for the previous tube need no second search against
            # it; should they fail to meet the rows now (the geometry jumped), one round of
            # refinement searches against the new tube.
            warm = None if searched else self._warm_tube(s, start)
            rounds = None if directions is None else s.warm_refine_iterations
            statics = self.statics.in_frame(psi)
            design = self.designer.design(ego_initial, intruders, directions, warm, deadline=s.deadline,
                                          refine_iterations=rounds, refine_when_short=searched, statics=statics,
                                          max_solves=s.max_solves, goal=self.sense.goal_for(psi))
        except (ReachCaError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            return self._previous_or_fallback(s, now, start, f"design failed: {exc}", dropped)
        ego_tube = self._ego_tube(s, ego_initial, design.controls)
        hints = {float(g.phase): (ks, design.directions[f])
                 for f, (g, ks) in enumerate(zip(self.designer.geometries, self.designer.row_ks))}
        check = self.check(design.controls, ego_initial, intruders, ego_tube, hints, settings=s, statics=statics,
                           full_bound=True)
        self._last_design = (start, tuple(active), design, row_directions(check, self.designer.row_times()))
        if not (check.finite and check.inside_bound):
            return self._previous_or_fallback(s, now, start, "designed tube failed the finite/bound check", dropped)
        sep = check.separation
        worst = intruders[sep.worst_intruder].track_id
        if check.safe:
            level, msg = "OK", (f"safe: verified margin {sep.worst_margin:+.3f} m "
                                f"(closest {worst} at t+{sep.worst_time:.2f} s)")
        elif sep.safe:
            level = "ERROR"
            msg = f"UNSAFE: the best tube keeps every intruder clear but{static_note(check)}"
        else:
            level = "ERROR"
            msg = (f"UNSAFE: no tube keeps {s.design.separation:.2f} m; best worst margin {sep.worst_margin:+.3f} m "
                   f"against {worst} at t+{sep.worst_time:.2f} s (program binds at t+{design.binding[0]:.2f} s "
                   f"on {intruders[design.binding[1]].track_id})")
        return self._settle(s, now, ego_initial, Plan(
            start, design.controls, "designed", level, dropped_note(msg, dropped), check, tuple(active), dropped,
            design, ego_tube, tuple(intruders), yaw=psi, sense=self.sense.declare(self.designer, design, ego_initial)))

    # -- what a cooperating avoider changes (core.cooperation) ---------------------------------
    def _families(self) -> tuple:
        """More constraint families for every designer (none here)."""
        return ()

    def _predictions(self, s: AvoiderSettings, start: float, psi: float, active: list[str]) -> list[IntruderTube]:
        """The tube of every active track over the horizon from `start`, in the design frame."""
        return [predict(rotate_track(self.tracks[i], psi), start, s.design.dt, s.design.steps, self.prediction)
                for i in active]

    def _prepare(self, s: AvoiderSettings, start: float) -> None:
        """Write this design's numbers of the extra families (none here)."""

    def _settle(self, s: AvoiderSettings, now: float, ego_initial: Ellipsoid, plan: Plan) -> Plan:
        """The plan to publish from a checked one (here: that one)."""
        return plan

    def _static_plan(self, s: AvoiderSettings, now: float, start: float, ego_initial: Ellipsoid, statics,
                     dropped: dict, psi: float) -> Plan:
        """No intruder in range, but the full bound leaves a static constraint: design the sets
        against the static constraints alone, and check them."""
        try:
            self._prepare(s, start)
            design = self.designer.design(ego_initial, [], warm=self._warm_tube(s, start), deadline=s.deadline,
                                          statics=statics, max_solves=s.max_solves)
        except (ReachCaError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            return self._previous_or_fallback(s, now, start, f"static-only design failed: {exc}", dropped)
        ego_tube = self._ego_tube(s, ego_initial, design.controls)
        check = self.check(design.controls, ego_initial, [], ego_tube, settings=s, statics=statics)
        self._last_design = (start, (), design, None)
        if not (check.finite and check.inside_bound):
            return self._previous_or_fallback(s, now, start, "designed tube failed the finite/bound check", dropped)
        st = check.static
        if check.safe:
            level, msg = "OK", (f"no intruder in range; sets designed inside the static constraints: margin "
                                f"{st.worst_margin:+.3f} m to {st.worst_name} at t+{st.worst_time:.2f} s")
        else:
            level, msg = "ERROR", f"UNSAFE: no intruder in range, but the best tube{static_note(check)}"
        return self._settle(s, now, ego_initial, Plan(start, design.controls, "designed", level,
                                                      dropped_note(msg, dropped), check, (), dropped, design,
                                                      ego_tube, (), yaw=psi))

    def check(self, tube: ControlTube, ego_initial: Ellipsoid, intruders: list[IntruderTube],
              ego_tube: ReachTube | None = None, hints: dict | None = None,
              settings: AvoiderSettings | None = None, statics: StaticConstraints | None = None,
              full_bound: bool = False) -> TubeCheck:
        """The independent check of a tube before it goes out (hints: starting directions for the
        verifier's search, e.g. the program's; they cannot make a margin larger than it is).
        settings: the plan's snapshot (default: the current `self.settings`). statics: static
        constraints in the design frame to check the tube against (core.static). full_bound: also
        check the full bound's tube from `ego_initial` for the alerts, in the same search."""
        s = self.settings if settings is None else settings
        finite = bool(np.all(np.isfinite(tube.centers)) and np.all(np.isfinite(tube.alpha)))
        if not finite:
            return TubeCheck(False, float("inf"), None)
        z = np.linalg.solve(np.linalg.cholesky(self.ubar.shape), (tube.centers - self.ubar.center).T).T
        # With the ancillary feedback the sets must leave beta_k of the bound to it.
        beta = self.designer.beta if len(self.designer.beta) == tube.steps else 0.0
        containment = float(np.max(np.linalg.norm(z, axis=1) + tube.a + beta))
        ego_tube = ego_tube or self._ego_tube(s, ego_initial, tube)
        static = verify_static(ego_tube, statics, s.verify_samples) if statics else None
        if not intruders:
            return TubeCheck(True, containment, None, static)
        checks = [Verification(ego_tube, intruders, hints, exact_below=CHECK_EXACT_BELOW)]
        if full_bound:
            checks.append(full_bound_check(self._ego_tube(s, ego_initial, self.designer.bound_tube()), intruders))
        reports = verify_many(checks, s.design.separation, s.verify_samples)
        held = (ego_initial, tuple(intruders), reports[1]) if full_bound else None
        return TubeCheck(True, containment, reports[0], static, held)

    def _alerts(self, plan: Plan, now: float, s: AvoiderSettings) -> tuple:
        """The graded alerts of `plan` (core.alerts): the full-bound tube from the plan's ego
        set checked against its intruders' tubes, and the designed tube's check."""
        self.alert_filter.settings = s.alerts
        assessed = {}
        if plan.intruder_tubes and plan.ego_tube is not None:
            et, full = plan.ego_tube, self.designer.bound_tube()
            before = full_bound_report(plan.check, et.initial, plan.intruder_tubes, s.design.separation, s.verify_samples,
                                       lambda: ReachTube(et.model, et.initial, full, s.design.nodes, et.disturbance))
            after = plan.check.separation if plan.check is not None else None
            alpha = float(plan.tube.alpha.mean()) if plan.design is not None else None
            assessed = assess([it.track_id for it in plan.intruder_tubes], before, after, alpha, s.alerts)
        return self.alert_filter.update(now, assessed, self.tracks)

    # -- pieces ----------------------------------------------------------------------------
    def _ego_tube(self, s: AvoiderSettings, ego_initial: Ellipsoid, controls: ControlTube) -> ReachTube:
        """The ego's tube under `controls`, carrying this plan's disturbance (and feedback)."""
        return ReachTube(self.model, ego_initial, controls, s.design.nodes, self.designer.disturbance)

    def _in_range(self, s: AvoiderSettings, start: float, dropped: dict) -> list[str]:
        """Track ids to design against, nearest first, at most max_intruders; others are noted."""
        dist = {tid: float(np.linalg.norm(tr.position - self.ego.state[:3])) for tid, tr in self.tracks.items()}
        order = sorted(dist, key=dist.get)
        active = []
        for tid in order:
            if dist[tid] > s.max_track_range:
                dropped[tid] = f"out of range: {dist[tid]:.1f} m (max_track_range {s.max_track_range} m)"
            elif len(active) >= s.design.max_intruders:
                dropped[tid] = f"beyond max_intruders = {s.design.max_intruders} (nearer tracks took the rows)"
            else:
                active.append(tid)
        return sorted(active)

    def _elapsed_steps(self, s: AvoiderSettings, start: float, then: float) -> int:
        return max(0, int(np.floor((start - then) / s.design.dt + 1e-9)))

    def _warm_directions(self, s: AvoiderSettings, start: float, active: list[str]) -> tuple[np.ndarray | None, bool]:
        """Directions (F, N, J, 3) for this design from the previous one (same tracks only),
        shifted by the elapsed steps, and whether they are the ones the check searched for the
        previous tube. Those are used when the previous design met every row; after one that
        could not (an encounter with no safe tube), the previous program's directions are
        returned, and the designer searches against the previous tube with this update's sets
        before its solve, as a shortfall would otherwise cost a second search and solve on every
        update."""
        if self._last_design is None:
            return None, False
        then, ids, design, checked = self._last_design
        if list(ids) != list(active):
            return None, False
        k = self._elapsed_steps(s, start, then)
        if not design.feasible or s.design.directions != "refine":
            checked = None
        d = design.directions if checked is None else checked
        if k >= d.shape[1]:
            return None, False
        return np.concatenate([d[:, k:], np.repeat(d[:, -1:], k, axis=1)], axis=1), checked is not None

    def _warm_tube(self, s: AvoiderSettings, start: float) -> ControlTube | None:
        """The previous design's tube shifted to `start`, its last set repeated at the end."""
        if self._last_design is None:
            return None
        then, _, design, _ = self._last_design
        tube = design.controls
        k = self._elapsed_steps(s, start, then)
        if k >= tube.steps:
            return None
        return tube.shifted(k, tube.set(tube.steps - 1))

    def _previous_or_fallback(self, s: AvoiderSettings, now: float, start: float, why: str, dropped: dict) -> Plan:
        """The newest designed tube, the one the controller flies, shifted to `start` while enough
        of it is left (WARN; ERROR with its margin when it was UNSAFE: an older safe tube was
        checked from a start the vehicle has left); else the fallback. Always shifted from that
        tube itself, never from a shifted copy, so the steps left are real steps of a design."""
        prev = self._last_flown
        if prev is not None:
            k = self._elapsed_steps(s, start, prev.start)
            left = prev.tube.steps - k
            if left >= s.min_previous_steps:
                tube = prev.tube.shifted(k, Ellipsoid(self.ubar.center, np.zeros_like(self.ubar.shape)))
                new_start, safe = prev.start + k * s.design.dt, prev.check is not None and prev.check.safe
                msg = f"{'' if safe else 'UNSAFE: '}{why}; flying the previous tube shifted by {k} steps ({left} left)"
                return Plan(new_start, tube, "previous", "WARN" if safe else "ERROR", dropped_note(msg, dropped), prev.check,
                            prev.tracks_used, dropped, feedback=prev.feedback)
        return self._fallback(s, now, f"{why}; no usable previous tube", dropped)

    def fallback(self, now: float, why: str) -> Plan:
        """The declared fallback (hover-hold, ERROR) at `now`, asked for by the caller (e.g. a node
        leaving its active state): `why` says who asked."""
        return with_time(self._fallback(self.settings, now, why), 0.0, self.settings)

    def _fallback(self, s: AvoiderSettings, now: float, why: str, dropped: dict | None = None) -> Plan:
        d = s.design
        hover = self.ubar.center if self.vehicle is None or self.vehicle.input_level == "torque" \
            else np.zeros(self.model.m)
        tube = ControlTube(d.dt, np.tile(hover, (d.steps, 1)), np.zeros(d.steps), self.ubar.shape)
        return Plan(now, tube, "fallback", "ERROR", f"{why}: hover-hold fallback (nominal hover, smallest set)",
                    None, (), dropped or {})
