"""The cost of avoiding: what keeping the separation took from the mission (docs/math.md section 17).

Every measure compares the flown (mitigated) path with the *nominal* flight: the same vehicle,
the same MPC, the same seed and noise, flying inside the plain bound Ubar with no avoider (the
flight it would have made if nothing had been in its way; in the core loop nothing reads the
intruders without an avoider, so this is also the flight without intruders). Paths are the true
positions sampled on the loop's clock and read as piecewise linear.

- closest: the least distance to any intruder over the piecewise-linear paths (m), and over the
  separation (`closest_ratio`);
- extra_path: the path length to the goal flown minus the nominal's (m, and over the nominal's:
  `extra_path_ratio`). A flight's path length to the goal is its length up to its first arrival
  within `goal_radius`; for a flight that never arrives, its whole length plus the straight
  distance from where it ended to the goal (the least it still had to fly), so a flight cut short
  far from the goal is not counted as shorter than one that got there;
- goal_time / nominal_goal_time: the first time within `goal_radius` of the goal (s, NaN when
  never); delay = goal_time - nominal_goal_time; in_time: the goal reached within the nominal
  time plus `allowance` (None when the nominal flight itself does not reach the goal);
- max_deviation: the largest distance of a flown sample from the nominal path (m);
- away_from_goal: the most the distance to the goal rose above its smallest value so far, on the
  way to the goal (up to its first arrival; m): how far the vehicle flew away from its goal at
  worst (0 for a flight that never turns back; settling about the goal after arriving is not
  counted);
- avoiding_time: how long the flown path was more than `deviation_tolerance` off the nominal
  path (s), the time spent avoiding.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from reach_ca.core.base.errors import InvalidInput

__all__ = ["CostSettings", "AvoidanceCost", "avoidance_cost", "COST_COLUMNS", "segment_min_distance",
           "path_distance", "format_cost"]


@dataclass(frozen=True)
class CostSettings:
    """goal_radius (m): the goal counts as reached within this distance; allowance (s): the
    goal is in time when reached within the nominal time plus this; deviation_tolerance (m): a
    flight further than this from the nominal path is avoiding."""

    goal_radius: float = 1.0
    allowance: float = 5.0
    deviation_tolerance: float = 1.0

    def __post_init__(self):
        for name in ("goal_radius", "allowance", "deviation_tolerance"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise InvalidInput(f"{name}: expected a finite number >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class AvoidanceCost:
    """The measures of the module docstring (metres, seconds; NaN where undefined)."""

    separation: float
    closest: float
    closest_ratio: float
    path_length: float
    nominal_path_length: float
    extra_path: float
    extra_path_ratio: float
    goal_time: float
    nominal_goal_time: float
    delay: float
    in_time: bool | None
    max_deviation: float
    away_from_goal: float
    avoiding_time: float
    allowance: float

    def as_dict(self) -> dict:
        return asdict(self)


COST_COLUMNS = tuple(f"cost_{name}" for name in AvoidanceCost.__dataclass_fields__ if name not in ("separation",
                                                                                                     "allowance"))


def segment_min_distance(rel: np.ndarray) -> np.ndarray:
    """Per segment of the piecewise-linear path through rel (T, 3), the least |r| on it (T - 1,)."""
    a, b = rel[:-1], rel[1:]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(-np.einsum("ij,ij->i", a, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return np.linalg.norm(a + np.where(dd > 0, s, 0.0)[:, None] * d, axis=1)


def path_distance(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(P,) the distance of each point (P, 3) from the polyline through path (T, 3)."""
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1)
    a, d = path[:-1], np.diff(path, axis=0)                                   # (S, 3)
    dd = np.einsum("ij,ij->i", d, d)
    rel = points[:, None, :] - a[None]                                        # (P, S, 3)
    s = np.clip(np.einsum("psk,sk->ps", rel, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    return np.linalg.norm(rel - s[..., None] * d[None], axis=2).min(axis=1)


def _goal_time(times: np.ndarray, path: np.ndarray, goal: np.ndarray, radius: float) -> float:
    inside = np.flatnonzero(np.linalg.norm(path - goal, axis=1) <= radius)
    return float(times[inside[0]]) if inside.size else math.nan


def _length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def _to_goal_length(times: np.ndarray, path: np.ndarray, goal: np.ndarray, t_goal: float) -> float:
    """The path length to the goal (m): up to the first arrival at t_goal, or, never arriving
    (t_goal NaN), the whole path plus the straight distance from its end to the goal."""
    if not math.isnan(t_goal):
        return _length(path[times <= t_goal + 1e-9])
    return _length(path) + float(np.linalg.norm(goal - path[-1]))


def avoidance_cost(times: np.ndarray, ego: np.ndarray, intruders: np.ndarray, nominal_times: np.ndarray,
                   nominal_ego: np.ndarray, goal, separation: float,
                   settings: CostSettings = CostSettings()) -> AvoidanceCost:
    """The cost of the flight (times (T,) s, ego (T, 3), intruders (J, T, 3) true positions, m)
    against its nominal flight (nominal_times (S,), nominal_ego (S, 3)) for the goal (3,)."""
    times, ego, nominal_times, nominal_ego = (np.asarray(x, dtype=float) for x in
                                              (times, ego, nominal_times, nominal_ego))
    intruders, goal = np.asarray(intruders, dtype=float), np.asarray(goal, dtype=float)
    if ego.shape != (len(times), 3) or nominal_ego.shape != (len(nominal_times), 3) or len(times) < 1 \
            or intruders.ndim != 3 or intruders.shape[1:] != ego.shape or goal.shape != (3,):
        raise InvalidInput(f"avoidance_cost: expected times (T,), ego (T, 3), intruders (J, T, 3), nominal (S,) and "
                           f"(S, 3), goal (3,); got {times.shape}, {ego.shape}, {intruders.shape}, "
                           f"{nominal_times.shape}, {nominal_ego.shape}, {goal.shape}")
    closest = min((float(segment_min_distance(intruders[j] - ego).min()) if len(times) > 1 else
                   float(np.linalg.norm(intruders[j, 0] - ego[0])) for j in range(intruders.shape[0])),
                  default=math.inf)
    t_goal = _goal_time(times, ego, goal, settings.goal_radius)
    t_nom = _goal_time(nominal_times, nominal_ego, goal, settings.goal_radius)
    length = _to_goal_length(times, ego, goal, t_goal)
    nominal_length = _to_goal_length(nominal_times, nominal_ego, goal, t_nom)
    deviation = path_distance(ego, nominal_ego)
    dt = np.diff(times, append=times[-1])
    to_goal = np.linalg.norm(ego - goal, axis=1)
    way = times <= (t_goal if not math.isnan(t_goal) else times[-1]) + 1e-9      # on the way to the goal
    in_time = None if math.isnan(t_nom) else bool(not math.isnan(t_goal) and t_goal <= t_nom + settings.allowance)
    return AvoidanceCost(
        separation=float(separation), closest=closest, closest_ratio=closest / float(separation),
        path_length=length, nominal_path_length=nominal_length, extra_path=length - nominal_length,
        extra_path_ratio=(length - nominal_length) / nominal_length if nominal_length > 0 else math.nan,
        goal_time=t_goal, nominal_goal_time=t_nom, delay=t_goal - t_nom, in_time=in_time,
        max_deviation=float(deviation.max()),
        away_from_goal=float(np.max(to_goal[way] - np.minimum.accumulate(to_goal[way]))),
        avoiding_time=float(dt[deviation > settings.deviation_tolerance].sum()), allowance=settings.allowance)


def format_cost(c: AvoidanceCost, indent: str = "  ") -> list[str]:
    """The cost as lines of a printed summary."""
    def num(v, unit=""):
        return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.2f}{unit}"
    goal = ("not reached" if math.isnan(c.goal_time) else f"reached at t = {c.goal_time:.2f} s") + \
        (f" (nominal {c.nominal_goal_time:.2f} s, delay {num(c.delay, ' s')}; "
         f"{'in time' if c.in_time else 'LATE'} within +{c.allowance:g} s)" if c.in_time is not None
         else " (the nominal flight does not reach it either)")
    return [f"{indent}closest approach   {c.closest:.2f} m = {c.closest_ratio:.2f} separations",
            f"{indent}extra path         {num(c.extra_path, ' m')} ({num(100 * c.extra_path_ratio, ' %')} of the "
            f"nominal {c.nominal_path_length:.1f} m)",
            f"{indent}goal               {goal}",
            f"{indent}deviation          at most {c.max_deviation:.2f} m from the nominal path, "
            f"{c.avoiding_time:.1f} s off it; flew {c.away_from_goal:.2f} m away from the goal at worst"]
