"""What one design update is asked for and what it returns: DesignSettings and Design (the
designer is core.design.designer; why the constraint rows sit where they do: its docstring)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from reach_ca.core.base.checks import as_positive
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.design.feedback import FeedbackSettings
from reach_ca.core.design.program import BACKENDS, CONTAINMENT_FORMS, OBJECTIVES, SOLVERS
from reach_ca.core.tubes.control_tube import ControlTube
from reach_ca.core.tubes.reach import DEFAULT_NODES

__all__ = ["DesignSettings", "Design", "ProgressGoal", "DIRECTION_MODES", "CONSTRAINT_SPACING", "OBJECTIVES"]

DIRECTION_MODES = ("fixed", "refine")
CONSTRAINT_SPACING = 0.125  # s: the largest gap between separation rows when chosen automatically


@dataclass(frozen=True)
class DesignSettings:
    """dt (s), steps N, separation (m, between the two vehicles' position sets), buffer (m, added
    to the separation in the program only; the verifier checks the plain separation), mu (N,)
    the size weights (paper's mu_k), smoothness (w_smooth), containment 'soc' | 'lmi', directions
    'fixed' (paper: from the nominal trajectories) | 'refine' (alternate, section 7),
    refine_iterations (max), refine_tol (relative objective gain to stop), constraint_phases
    (rows per step: 1 = the paper's grid points only; 0 = automatic, rows at most
    CONSTRAINT_SPACING apart), nodes (Gauss-Legendre points per step),
    max_intruders (the most intruders one design takes), penalty (exact-penalty weight per metre
    of shortfall), backend (the program's implementation, program.BACKENDS: 'auto' assembles the
    SOC form for Clarabel and states the LMI form in CVXPY). solver (program.SOLVERS): the assembled
    form's solver, 'clarabel' or 'generated' (one made for the program's structure, built and cached
    on first use, Clarabel meanwhile and as the fallback; docs/math.md section 6). feedback: the ancillary feedback
    of the disturbance's rigid tube (core.design.feedback.FeedbackSettings: on by default
    whenever the vehicle's disturbance W is not zero, 'off' for the open-loop term).
    objective (program.OBJECTIVES): 'size', the paper's (the sets as large as possible), or
    'progress' (docs/math.md section 17: the size less progress_weight per metre of RMS deviation
    of the ego's mean path from the goal-directed one, with the preferred sense as a pull of
    sense_fraction of that weight to the chosen side and forward_fraction along the goal,
    sense_fraction^2 + forward_fraction^2 <= 1, and lag_fraction of the weight per metre of mean
    lag behind the goal-directed path). sense_hysteresis (m): the preferred side flips only once
    a design's mean path lies this far on the other side (core.online.sense)."""

    dt: float = 0.25
    steps: int = 20
    separation: float = 1.0
    buffer: float = 0.005
    mu: tuple = ()
    smoothness: float = 0.1
    containment: str = "soc"
    directions: str = "refine"
    refine_iterations: int = 5
    refine_tol: float = 1e-4
    constraint_phases: int = 0
    nodes: int = DEFAULT_NODES
    max_intruders: int = 8
    penalty: float = 1e3
    backend: str = "auto"
    solver: str = "clarabel"
    feedback: FeedbackSettings = field(default_factory=FeedbackSettings)
    objective: str = "size"
    progress_weight: float = 0.1
    sense_fraction: float = 0.5
    forward_fraction: float = 0.0
    lag_fraction: float = 1.0
    sense_hysteresis: float = 1.0

    def __post_init__(self):
        as_positive(self.dt, "dt")
        as_positive(self.separation, "separation", allow_zero=True)
        as_positive(self.buffer, "buffer", allow_zero=True)
        as_positive(self.smoothness, "smoothness", allow_zero=True)
        as_positive(self.penalty, "penalty")
        if int(self.constraint_phases) < 0:
            raise InvalidInput(f"constraint_phases: expected 0 (automatic) or an integer >= 1, got {self.constraint_phases}")
        object.__setattr__(self, "constraint_phases", int(self.constraint_phases))
        for name in ("steps", "max_intruders", "nodes"):
            if int(getattr(self, name)) < 1:
                raise InvalidInput(f"{name}: expected an integer >= 1, got {getattr(self, name)}")
            object.__setattr__(self, name, int(getattr(self, name)))
        if int(self.refine_iterations) < 0:
            raise InvalidInput(f"refine_iterations: expected an integer >= 0, got {self.refine_iterations}")
        if self.containment not in CONTAINMENT_FORMS:
            raise InvalidInput(f"containment: expected one of {CONTAINMENT_FORMS}, got {self.containment!r}")
        if self.backend not in BACKENDS:
            raise InvalidInput(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "clarabel" and self.containment != "soc":
            raise InvalidInput("backend 'clarabel' assembles the SOC form only; containment 'lmi' needs 'cvxpy' or 'auto'")
        if self.solver not in SOLVERS:
            raise InvalidInput(f"solver: expected one of {SOLVERS}, got {self.solver!r}")
        if self.objective not in OBJECTIVES:
            raise InvalidInput(f"objective: expected one of {OBJECTIVES}, got {self.objective!r}")
        if self.objective != "size" and self.backend == "cvxpy":
            raise InvalidInput(f"objective {self.objective!r} is assembled for Clarabel: backend 'auto' or 'clarabel'")
        for name in ("progress_weight", "sense_fraction", "forward_fraction", "lag_fraction", "sense_hysteresis"):
            as_positive(getattr(self, name), name, allow_zero=True)
        if self.sense_fraction ** 2 + self.forward_fraction ** 2 > 1 + 1e-12:
            raise InvalidInput(f"sense_fraction^2 + forward_fraction^2 must be <= 1 (the nominal path stays the "
                               f"optimum), got {self.sense_fraction}, {self.forward_fraction}")
        if self.directions not in DIRECTION_MODES:
            raise InvalidInput(f"directions: expected one of {DIRECTION_MODES}, got {self.directions!r}")
        mu = np.ones(self.steps) if len(self.mu) == 0 else np.asarray(self.mu, dtype=float)
        if mu.shape != (self.steps,) or np.any(mu < 0) or not np.all(np.isfinite(mu)):
            raise InvalidInput(f"mu: expected {self.steps} finite weights >= 0, got shape {np.shape(self.mu)}")
        object.__setattr__(self, "mu", tuple(float(v) for v in mu))

    @property
    def rows_per_step(self) -> int:
        """F: constraint_phases, or when 0 the fewest that keep rows CONSTRAINT_SPACING apart
        (derived, not stored, so dataclasses.replace(settings, dt=...) re-derives it)."""
        if self.constraint_phases > 0:
            return self.constraint_phases
        return max(1, int(np.ceil(self.dt / CONSTRAINT_SPACING - 1e-9)))

    @property
    def phases(self) -> np.ndarray:
        """The constraint phases (s) within a step: 0, dt/F, ..., (F-1) dt/F."""
        f = self.rows_per_step
        return np.arange(f) * self.dt / f


@dataclass(frozen=True)
class ProgressGoal:
    """What the progress objective aims at, in the design frame: goal (3,) m, the position the
    downstream controller flies to; speed (m/s) its cruise speed toward it (0: no goal-directed
    path is known, the bound's centre is taken as the goal-directed input); side: the preferred
    lateral sense, +1 to the right of the goal direction, -1 to the left, 0 none."""

    goal: tuple = (0.0, 0.0, 0.0)
    speed: float = 0.0
    side: int = 1

    def __post_init__(self):
        goal = np.asarray(self.goal, dtype=float)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise InvalidInput(f"ProgressGoal: expected a finite goal (3,) m, got {self.goal}")
        as_positive(self.speed, "ProgressGoal speed (m/s)", allow_zero=True)
        if self.side not in (-1, 0, 1):
            raise InvalidInput(f"ProgressGoal side: expected -1 (left), 0 or +1 (right), got {self.side}")
        object.__setattr__(self, "goal", tuple(float(v) for v in goal))


@dataclass(frozen=True, eq=False)
class Design:
    """The result of one update.

    controls: the designed ControlTube (physical input units). directions (F, N, J, 3): the unit
    separating directions of the last solve, per constraint phase, row and intruder (row r of
    phase 0 is t = (r+1) dt; of phase f > 0, t = r dt + f dt / F). planned_margin (F, N, J):
    distance minus separation along them (m; the program's view, not the verifier's).
    shortfall: the largest slack (m), 0 when the program found a design meeting every row.
    binding: (time s, intruder index) of the smallest planned margin. objective_fixed: the
    optimum with the first directions; objective: after refinement; history: the objective of
    every solve along the alternation kept, in order. solve_time: solver wall time of all solves
    (s); refine_time: direction searches (s); solutions: the number of solves. starts: the
    direction starts alternated from (1: the given or nominal ones; more when a design from the
    nominal ones fell short and the perpendicular starts were tried, see `design`).
    static_margin (F, N, K): with static constraints (core.static), the planned margin of every
    face and obstacle row (m, clearance subtracted; the program's view, not the verifier's), and
    static_directions (F, N, K, 3) the rows' directions (the face normals, the obstacles' searched
    directions); None without. cut: why the direction refinement stopped before its rounds, its
    tolerance or a start meeting every row ('' when it did not: see `refinement_cut`), e.g. the
    design's deadline (wall time, the node's) or its solve budget (counted, the core loop's).
    """

    controls: ControlTube
    directions: np.ndarray
    planned_margin: np.ndarray
    shortfall: float
    binding: tuple
    objective_fixed: float
    objective: float
    history: tuple
    solve_time: float
    refine_time: float
    solutions: int
    starts: int = 1
    static_margin: np.ndarray | None = None
    static_directions: np.ndarray | None = None
    cut: str = ""

    @property
    def refinement_cut(self) -> bool:
        """The refinement was cut short by the design's budget or a failed solve (`cut` says which)."""
        return bool(self.cut)

    @property
    def refinement_gain(self) -> float:
        return self.objective - self.objective_fixed

    @property
    def feasible(self) -> bool:
        """The program met every separation row without slack."""
        return self.shortfall <= 1e-6

