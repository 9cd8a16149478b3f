"""The preferred sense of a resolution, as pilots use it, kept between plans (docs/math.md section 17).

For a head-on or converging encounter the rules of the air turn to the right; failing that a
climb or a descent; never backwards while a lateral resolution exists. The progress objective
(core.design.designer.progress_terms) prices a metre of the ego's mean displacement from the
goal-directed path at about progress_weight (1 - sense_fraction) to the preferred side,
progress_weight to climb or descend, progress_weight (1 + sense_fraction) to the other side and
progress_weight (1 + lag_fraction) backwards (at the defaults: 0.5, 1, 1.5, 2). `SenseKeeper`
holds the side between plans: it starts on the right and changes only when a design's mean path
lies more than `sense_hysteresis` metres on the other side (the encounter left no cheaper way),
and it returns to the right once no intruder is in range. So a resolution does not flip from
plan to plan.
"""

from __future__ import annotations

import numpy as np

from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.settings import ProgressGoal
from reach_ca.core.dynamics.levels import heading_rotation

__all__ = ["SenseKeeper", "SIDES"]

SIDES = {1: "right", -1: "left", 0: "none"}


class SenseKeeper:
    """The goal (world frame) the downstream controller flies to, its cruise speed, and the
    preferred side held between plans (the module docstring)."""

    def __init__(self):
        self.goal: np.ndarray | None = None
        self.speed = 0.0
        self.side = 1
        self.note = "right (the rules of the air)"
        self.lateral = 0.0
        self.asked: ProgressGoal | None = None

    def set_goal(self, goal, speed: float) -> None:
        """goal (3,) m world frame; speed (m/s) >= 0: the downstream controller's cruise speed
        (0: the bound's centre is its goal-directed input)."""
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)) or not (np.isfinite(speed) and speed >= 0):
            raise InvalidInput(f"set_goal: expected a finite goal (3,) m and a speed >= 0 m/s, got {goal}, {speed}")
        self.goal, self.speed = goal, float(speed)

    def goal_for(self, psi: float) -> ProgressGoal | None:
        """The goal in the design frame at yaw psi (None: no goal set), kept for `after`."""
        self.asked = None if self.goal is None else ProgressGoal(tuple(heading_rotation(psi).T @ self.goal),
                                                                 self.speed, self.side)
        return self.asked

    def reset(self) -> None:
        """No intruder in range: the next resolution starts on the right again."""
        if self.side != 1:
            self.side, self.note = 1, "right (the rules of the air; the last resolution is over)"
        self.lateral = 0.0

    def after(self, designer, design, ego_initial, hysteresis: float) -> None:
        """Hold or change the side after a design asked for the goal of the last `goal_for`: the
        mean lateral displacement (m, + right) of its mean path from the goal-directed one;
        beyond `hysteresis` on the other side, the side follows the design."""
        goal = self.asked
        if goal is None or designer.settings.objective == "size" or goal.side == 0:
            return
        terms = designer.progress_terms(ego_initial, goal)
        z, _ = designer._normalised(design.controls)
        y = np.stack([(lift @ z.ravel()).reshape(-1, 3) for lift in designer.lifts])          # (F, N, 3)
        shift = (y - terms.y_nominal).reshape(-1, 3).mean(axis=0)
        to_goal = np.asarray(goal.goal) - designer.C @ ego_initial.center
        right = np.cross(to_goal, (0.0, 0.0, 1.0))
        norm = float(np.linalg.norm(right))
        if norm < 1e-6:
            return
        self.lateral = float(shift @ right / norm)
        if self.lateral * self.side < -hysteresis:
            self.side = -self.side
            self.note = (f"{SIDES[self.side]} (the design passed {abs(self.lateral):.1f} m on that side, "
                         f"beyond the {hysteresis:g} m hysteresis)")

    def watch(self, active: list) -> list:
        """The tracks a plan designs against, passed through; with none in range, reset."""
        if not active:
            self.reset()
        return active

    def declare(self, designer, design, ego_initial) -> str:
        """After a design: hold or change the side (`after`, the designer's sense_hysteresis),
        and the preferred sense as the plan declares it ('' with the size objective or without
        a goal)."""
        self.after(designer, design, ego_initial, designer.settings.sense_hysteresis)
        return self.note if designer.settings.objective != "size" and self.goal is not None else ""
