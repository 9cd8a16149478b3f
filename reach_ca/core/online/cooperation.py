"""The avoider of a cooperating vehicle: designs against its peers' committed tubes and keeps its
own commitments (docs/math.md section 12, core.commitment).

`CooperativeAvoider` is a `RecedingHorizonAvoider` that also receives its peers' `Commitment`s
and publishes one with every plan it commits to. The rules, each named in `Plan.rules` when it
fires (and on the node's diagnostics):

- prediction: a peer with a live commitment (received within `link_timeout` of its sending) is
  predicted by that tube, its position sets grown by the peer's model error and by
  `generations` allowances (the commitment generations in flight: 1 + the link latency in plan
  periods; a receiver may be that many behind, each at most one allowance away). A peer whose
  commitments stopped is predicted from its track at constant velocity: `link lost`.
- first contact: the first commitment is designed without a commitment of its own to keep:
  `first contact` (renewed).
- nesting: every later design keeps each of its control sets inside the committed one on the
  shared steps (one cone per step) and is committed when its initial set leaves the commitment
  by at most `allowance` (core.commitment.nesting_excess): `nested`.
- hold: when the fresh estimate is farther than that, the vehicle flies on in its commitment
  (checked against the current predictions) while `min_previous_steps` of it are left: `hold`.
  A design that fails (solver, overrun) flies the commitment on too, with the committed plan's
  verdict (`hold: the design failed`), never an older tube that passed its check: the peers pad
  for the commitment, and a vehicle that left it without a renewal would break their tubes.
- renewal: when the commitment cannot be held (run out, off its grid, a changed model or a
  moved bound, `retrim`), or a
  nested design is unsafe against an intruder or a peer that has priority, the vehicle designs
  afresh and commits that tube marked renewed: `renewed` (with the reason).
- priority (the tie-break of symmetric encounters): priority by id, the smaller first (numbers
  in ids compared as numbers: uav2 before uav10). A nested design unsafe against a peer of
  lower priority is kept, `keep priority`: that peer yields with its own renewal at its next
  plan; against a peer of higher priority, or a non-cooperative intruder, the vehicle designs
  afresh, `yield`.
- recheck: a commitment that arrived during a design (the node's callbacks run between) is
  checked against the plan before it is published: `recheck`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.online.commitment import Commitment, cone_targets, nest_values, nesting_excess, nesting_gap, nesting_rows
from reach_ca.core.sets.ellipsoid import Ellipsoid
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.tubes.intruder import IntruderTube, predict
from reach_ca.core.dynamics.levels import control_bound, level_model, rotate_track
from reach_ca.core.dynamics.models import LinearModel, Vehicle
from reach_ca.core.design.static import NO_STATICS, StaticConstraints
from reach_ca.core.tubes.disturbance_term import centre_drift
from reach_ca.core.tubes.reach import ReachTube
from reach_ca.core.online.plan import dropped_note
from reach_ca.core.online.receding import AvoiderSettings, Plan, RecedingHorizonAvoider

__all__ = ["CooperationSettings", "CooperativeAvoider", "RULES", "priority_key"]

RULES = ("first contact", "nested", "hold", "renewed", "yield", "keep priority", "link lost", "recheck")


@dataclass(frozen=True)
class CooperationSettings:
    """vehicle_id: this vehicle's id (its tracks and commitments carry it; the tie-break gives
    way to the peer with the smaller id, numbers in ids compared as numbers). allowance (m): how far a nested
    design's initial set may leave the commitment. generations: commitment generations a
    receiver may be behind (1 + ceil(latency / plan period)). link_timeout (s): a peer's
    commitment older than this is no longer used. model_error (m): this vehicle's, sent with
    its commitments."""

    vehicle_id: str
    allowance: float = 0.5
    generations: int = 2
    link_timeout: float = 1.0
    model_error: float = 0.0

    def __post_init__(self):
        as_positive(self.allowance, "cooperation allowance", allow_zero=True)
        as_positive(self.link_timeout, "cooperation link_timeout")
        as_positive(self.model_error, "cooperation model_error", allow_zero=True)
        if int(self.generations) < 1:
            raise InvalidInput(f"cooperation generations: expected an integer >= 1, got {self.generations}")


def priority_key(vehicle_id: str) -> tuple:
    """Sort key of the tie-break: digits compared as numbers (uav2 before uav10)."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", vehicle_id))


class CooperativeAvoider(RecedingHorizonAvoider):
    """See the module docstring. Plans carry the Commitment to publish (Plan.commitment, None
    while holding) and the rules that fired (Plan.rules)."""

    def __init__(self, model: LinearModel, ubar: Ellipsoid, settings: AvoiderSettings, cooperation: CooperationSettings,
                 vehicle: Vehicle | None = None, bound: tuple | None = None,
                 statics: StaticConstraints = NO_STATICS):
        self.cooperation = cooperation
        self.commitments: dict[str, Commitment] = {}
        self.own: Commitment | None = None
        self._sequence = 0
        self._mode = "nested"
        self._lost: list = []
        self._ids: list = []
        self._renew_reason = ""
        self._seen: dict = {}
        self._own_plan: Plan | None = None       # the plan `own` was committed with (its check, feedback)
        self._active_mode, self._active_reason = "first contact", ""
        super().__init__(model, ubar, settings, vehicle, bound, statics)
        if vehicle is not None and vehicle.input_level not in ("acceleration", "torque"):
            # The attitude level is linearised about the current trim: a new trim is a new model,
            # and a commitment made in one model cannot be nested in by a design in another.
            raise InvalidInput(f"cooperation: input level {vehicle.input_level!r} re-linearises with the speed; "
                               "committed tubes need one fixed model (the acceleration or torque level)")

    @classmethod
    def for_vehicle(cls, vehicle: Vehicle, center, semi_axes, settings: AvoiderSettings,
                    cooperation: CooperationSettings, statics: StaticConstraints = NO_STATICS
                    ) -> "CooperativeAvoider":
        """The cooperating avoider of `vehicle` at its input level (acceleration or torque);
        `statics`: its static constraints (world frame, core.static)."""
        return cls(level_model(vehicle), control_bound(vehicle, center, semi_axes), settings, cooperation, vehicle,
                   (tuple(center), tuple(semi_axes)), statics)

    # -- inputs ----------------------------------------------------------------------------
    def update_commitment(self, commitment: Commitment) -> bool:
        """Keep a peer's commitment if it is newer than the one held (by sequence, then by
        sending time: a held commitment is sent again as a heartbeat); returns whether it was
        kept. A vehicle's own commitments are ignored."""
        peer = commitment.vehicle_id
        if peer == self.cooperation.vehicle_id:
            return False
        held = self.commitments.get(peer)
        if held is not None and (held.sequence, held.sent) >= (commitment.sequence, commitment.sent):
            return False
        self.commitments[peer] = commitment
        return True

    def live(self, now: float) -> dict[str, Commitment]:
        """Peers' commitments sent within link_timeout of `now`."""
        limit = self.cooperation.link_timeout
        return {p: c for p, c in self.commitments.items() if now - c.sent <= limit}

    # -- the hooks of RecedingHorizonAvoider ---------------------------------------------------
    def plan(self, now: float) -> Plan:
        plan = super().plan(now)
        if plan.commitment is not None and plan.commitment is self.own and plan.source in ("designed", "bound"):
            self._own_plan = plan
        return plan

    def _previous_or_fallback(self, s: AvoiderSettings, now: float, start: float, why: str, dropped: dict) -> Plan:
        """After a failed design: the commitment flown on, shifted to `start`, while
        `min_previous_steps` of it are left (a heartbeat: still committed to it), with the
        committed plan's check and feedback; else the fallback. Without a commitment, the base's."""
        own, committed = self.own, self._own_plan
        if own is None or committed is None:
            return super()._previous_or_fallback(s, now, start, why, dropped)
        k = int(round((start - own.start) / own.dt))
        left = own.tube.controls.steps - k
        if k < 0 or left < s.min_previous_steps:
            return self._fallback(s, now, f"{why}; {left} steps of the commitment left", dropped)
        tube = own.tube.controls.shifted(k, Ellipsoid(self.ubar.center, np.zeros_like(self.ubar.shape)))
        self.own = replace(own, sent=now)
        safe = committed.check is not None and committed.check.safe
        msg = f"{'' if safe else 'UNSAFE: '}{why}; flying the commitment shifted by {k} steps ({left} left)"
        return Plan(own.start + k * own.dt, tube, "previous", "WARN" if safe else "ERROR", dropped_note(msg, dropped),
                    committed.check, committed.tracks_used, dropped, feedback=committed.feedback, yaw=committed.yaw,
                    commitment=self.own, rules=("hold: the design failed",))

    def _families(self) -> tuple:
        return (nesting_rows,)

    def _predictions(self, s: AvoiderSettings, start: float, psi: float, active: list[str]) -> list[IntruderTube]:
        live = self.live(start)
        g = self.cooperation.generations
        out, lost = [], []
        for tid in active:
            c = live.get(tid)
            if c is not None:
                out.append(c.prediction(start, s.design.steps, c.model_error + g * c.allowance))
            else:
                if tid in self.commitments:
                    lost.append(tid)
                out.append(predict(rotate_track(self.tracks[tid], psi), start, s.design.dt, s.design.steps,
                                   self.prediction))
        self._lost = lost
        self._seen = {p: c.sequence for p, c in live.items()}
        self._ids = list(active)
        return out

    def _prepare(self, s: AvoiderSettings, start: float) -> None:
        own = self.own
        mode, reason = "nested", ""
        if self._mode == "renew":
            mode, reason = "renew", self._renew_reason
        elif own is None:
            mode = "first contact"
        else:
            try:
                a_old, z_old = cone_targets(own, start, s.design.steps, self.ubar)
            except InvalidInput:
                mode, reason = "renew", "off the commitment's grid"
            else:
                if own.tube.model is not self.model:
                    mode, reason = "renew", "the model changed"
                elif not np.allclose(own.bound.center, self.ubar.center):
                    why = self.retrim_reason
                    mode, reason = "renew", "the control bound moved" + (f" ({why})" if why else "")
        if mode != "nested":
            a_old, z_old = cone_targets(None, start, s.design.steps, self.ubar)
        self.designer.write("nest", nest_values(a_old, z_old))
        self._active_mode, self._active_reason = mode, reason

    def _settle(self, s: AvoiderSettings, now: float, ego_initial: Ellipsoid, plan: Plan) -> Plan:
        if plan.source == "bound":
            # No track in range: nothing was predicted or prepared for this plan.
            self._lost, self._seen = [], {}
            self._prepare(s, plan.start)
        rules = [f"link lost: {', '.join(self._lost)} (constant-velocity prediction)"] if self._lost else []
        mode = self._active_mode
        recheck = self._recheck(s, plan)
        if recheck is not None:
            rules.append(recheck)
        if plan.tube is None or plan.source not in ("designed", "bound"):
            return replace(plan, rules=tuple(rules))
        if mode == "nested":
            own = self.own
            if plan.source == "bound":
                # Nothing in range: the largest nested tube, the committed sets and then Ubar.
                k = int(round((plan.start - own.start) / own.dt))
                plan = replace(plan, tube=own.tube.controls.shifted(k, self.ubar),
                               ego_tube=self._ego_tube(s, ego_initial, own.tube.controls.shifted(k, self.ubar)))
            gap = nesting_gap(plan.tube, plan.start, own, self.ubar)
            excess = nesting_excess(own, plan.start, ego_initial, s.design.steps)
            safe = plan.check is not None and plan.check.safe
            if gap <= 1e-6 and excess <= self.cooperation.allowance:
                if not safe:
                    who = self._yield_to(plan)
                    if who is not None:
                        return self._renewed(s, now, f"yield to {who}", rules)
                    rules.append(f"keep priority over {self._worst_id(plan)}")
                return self._commit(s, now, ego_initial, plan, False, rules + [f"nested (initial set within "
                                                                                f"{excess:.2f} m)"])
            why = (f"estimate {excess:.2f} m outside the commitment (allowance {self.cooperation.allowance} m)"
                   if gap <= 1e-6 else f"sets {gap:.2g} outside the committed ones")
            held = self._hold(s, now, ego_initial, plan, why, rules)
            if held is not None:
                return held
            return self._renewed(s, now, f"cannot hold ({why})", rules)
        reason = "first contact" if mode == "first contact" else f"renewed: {self._active_reason}"
        return self._commit(s, now, ego_initial, plan, True, rules + [reason])

    # -- pieces ----------------------------------------------------------------------------
    def _commit(self, s: AvoiderSettings, now: float, ego_initial: Ellipsoid, plan: Plan, renewed: bool,
                rules: list) -> Plan:
        self._sequence += 1
        c = self.cooperation
        commitment = Commitment(c.vehicle_id, self._sequence, plan.start,
                                ReachTube(self.model, ego_initial, plan.tube, s.design.nodes), self.ubar, renewed,
                                c.allowance, c.model_error + self._disturbance_excess(s), now)
        self.own = commitment
        return replace(plan, commitment=commitment, rules=tuple(rules))

    def _disturbance_excess(self, s: AvoiderSettings) -> float:
        """How far this vehicle may leave its committed tube, which the commitment message carries
        without W's term (m): the W spread's width (the feedback's error set) plus the drift W's
        centre gives the nominal; sent in the commitment's model_error, which receivers add to the
        separation. 0 without a disturbance."""
        td = self.designer.disturbance
        if td is None:
            return 0.0
        return (self.disturbance_widths()[0] or 0.0) + centre_drift(self.model, td, s.design.dt, s.design.steps)

    def _renewed(self, s: AvoiderSettings, now: float, reason: str, rules: list) -> Plan:
        """Plan again without the nesting cones and commit the result as renewed."""
        self._mode, self._renew_reason = "renew", reason
        try:
            plan = RecedingHorizonAvoider._plan(self, now, s)
        finally:
            self._mode, self._renew_reason = "nested", ""
        return replace(plan, rules=tuple(rules) + plan.rules)

    def _hold(self, s: AvoiderSettings, now: float, ego_initial: Ellipsoid, plan: Plan, why: str,
              rules: list) -> Plan | None:
        """Fly on in the own commitment, shifted to the plan's start, if enough of it is left and
        it passes the check against this plan's predictions."""
        own = self.own
        k = int(round((plan.start - own.start) / own.dt))
        controls = own.tube.controls
        left = controls.steps - k
        if left < s.min_previous_steps:
            return None
        last = controls.set(controls.steps - 1)
        tube = controls.shifted(k, Ellipsoid(last.center, np.zeros_like(last.shape)))
        check = self.check(tube, ego_initial, list(plan.intruder_tubes), settings=s, full_bound=True)
        if not check.safe:
            return None
        msg = f"holding the commitment ({why}; {left} steps left)"
        self.own = replace(own, sent=now)                  # the heartbeat: still committed to it
        return Plan(plan.start, tube, "committed", "OK" if plan.level == "OK" else "WARN", msg, check,
                    plan.tracks_used, plan.tracks_dropped, None, self._ego_tube(s, ego_initial, tube),
                    plan.intruder_tubes, yaw=plan.yaw, commitment=self.own, rules=tuple(rules) + (f"hold: {why}",))

    def _worst_id(self, plan: Plan) -> str:
        return plan.intruder_tubes[plan.check.separation.worst_intruder].track_id

    def _yield_to(self, plan: Plan) -> str | None:
        """The intruder or higher-priority peer an unsafe nested design must give way to, or None
        when the worst one is a peer this vehicle has priority over."""
        sep = plan.check.separation if plan.check is not None else None
        if sep is None:
            return "the tube check"
        worst = self._worst_id(plan)
        peer = self.commitments.get(worst)
        if peer is None:
            return worst                                  # a non-cooperative intruder: avoid it afresh
        return worst if priority_key(worst) < priority_key(self.cooperation.vehicle_id) else None

    def _recheck(self, s: AvoiderSettings, plan: Plan) -> str | None:
        """A commitment that arrived after this plan's predictions were made: check the plan's
        tube against it, and say what was found."""
        newer = [p for p, c in self.commitments.items() if p in self._seen and c.sequence > self._seen[p]]
        if not newer or plan.tube is None or plan.ego_tube is None:
            return None
        tubes = [self.commitments[p].prediction(plan.start, s.design.steps) for p in newer]
        report = self.check(plan.tube, plan.ego_tube.initial, tubes, plan.ego_tube, settings=s).separation
        verdict = "clear" if report.safe else f"CONFLICT (margin {report.worst_margin:+.2f} m)"
        return f"recheck against newer commitments of {', '.join(newer)}: {verdict}"
