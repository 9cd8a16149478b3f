"""Fleet files: K cooperating vehicles, the link between them and non-cooperative intruders
(docs/fleet.md has the schema).

A fleet file holds the keys of a scenario file that every vehicle shares (vehicle_file,
input_level, control_bound, separation, dt, horizon, confidence, weights, design, simulation,
validity), a `fleet` section (the vehicles: a list, or antipodal points on a `circle`, or
`streams`), a `link` section and optional non-cooperative `intruders`. Each vehicle becomes an
ordinary `Scenario` (core.scenario) whose intruders are the other vehicles and the intruders at
t = 0, so a vehicle's settings, model and model error are those of a one-vehicle scenario.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from reach_ca.core.base.checks import as_positive, as_vector, check_keys
from reach_ca.core.base.errors import InvalidInput
from reach_ca.core.scenarios.scenario import Scenario, _read_yaml, scenario_from_dict, vehicle_of

__all__ = ["LinkSettings", "FleetMember", "FleetScenario", "load_fleet", "fleet_from_dict", "random_fleet"]

SHARED = ("vehicle", "vehicle_file", "input_level", "control_bound", "separation", "dt", "horizon", "confidence",
          "weights", "design", "simulation", "validity")


@dataclass(frozen=True)
class LinkSettings:
    """What each vehicle hears of the others: tracks and commitments at `rate` (Hz), `latency`
    (s) late, each message lost with probability `loss`; the tracks' one-sigma noise
    position_noise (m) and velocity_noise (m/s); accel_sigma (m/s^2): the bound a peer's
    constant-velocity prediction assumes when its commitments stop."""

    rate: float = 10.0
    latency: float = 0.1
    loss: float = 0.0
    position_noise: float = 0.1
    velocity_noise: float = 0.05
    accel_sigma: float = 2.0

    def __post_init__(self):
        as_positive(self.rate, "link.rate")
        for name in ("latency", "position_noise", "velocity_noise", "accel_sigma"):
            as_positive(getattr(self, name), f"link.{name}", allow_zero=True)
        if not 0.0 <= self.loss < 1.0:
            raise InvalidInput(f"link.loss: expected a probability in [0, 1), got {self.loss}")


@dataclass(frozen=True)
class FleetMember:
    """One cooperating vehicle: its id and its one-vehicle scenario (start, goal, settings)."""

    vehicle_id: str
    scenario: Scenario


@dataclass(frozen=True)
class FleetScenario:
    """members: the cooperating vehicles; intruders: the non-cooperative tracks at t = 0 (they
    fly at constant velocity and share nothing); link; allowance (m) and link_timeout (s) of
    the commitments (core.cooperation); cooperate: False predicts every peer from its track
    (the comparison without commitments); duration (s) of the flight; goal_tolerance (m):
    a vehicle within this of its goal has arrived."""

    name: str
    description: str
    members: tuple
    intruders: tuple
    link: LinkSettings
    allowance: float
    link_timeout: float
    cooperate: bool
    duration: float
    goal_tolerance: float
    source: str = ""

    @property
    def ids(self) -> tuple:
        return tuple(m.vehicle_id for m in self.members)

    @property
    def separation(self) -> float:
        return self.members[0].scenario.settings.separation

    def trim_of(self, k: int, heading=None) -> np.ndarray:
        """The cruise input member k's bound is centred on (the level's units; zero but at the
        acceleration level: drag times the cruise velocity along `heading` (3,), by default
        from its start toward its goal)."""
        sc = self.members[k].scenario
        if sc.level != "acceleration":
            return np.zeros(3)
        heading = sc.goal - sc.ego.state[:3] if heading is None else np.asarray(heading, dtype=float)
        return np.asarray(sc.vehicle.drag) * sc.cruise_speed * heading / np.linalg.norm(heading)

    def braking_distance(self, k: int) -> float:
        """Within this distance of its goal (m) member k centres its bound on hover: 1.5 times
        the distance to stop from cruise with the bound's smallest horizontal semi-axis."""
        sc = self.members[k].scenario
        decel = min(sc.bound_semi_axes[:2])
        return 1.5 * sc.cruise_speed**2 / (2.0 * decel)


def load_fleet(path) -> FleetScenario:
    """Read a fleet file (YAML); errors name the key and what was expected."""
    path = Path(path)
    return fleet_from_dict(_read_yaml(path), path.parent, str(path))


def _circle(spec: dict) -> list[dict]:
    """Antipodal swaps: `count` vehicles evenly on a circle, each flying to the opposite point."""
    center = as_vector(spec.get("center", [0.0, 0.0, 20.0]), "fleet.circle.center", 3)
    radius = as_positive(spec.get("radius", 20.0), "fleet.circle.radius")
    count = int(spec.get("count", 4))
    if count < 2:
        raise InvalidInput(f"fleet.circle.count: expected at least 2 vehicles, got {count}")
    phase = np.radians(float(spec.get("phase_deg", 0.0)))
    out = []
    for i in range(count):
        ang = phase + 2 * np.pi * i / count
        offset = radius * np.array([np.cos(ang), np.sin(ang), 0.0])
        out.append({"id": f"uav{i + 1}", "position": (center + offset).tolist(), "goal": (center - offset).tolist()})
    return out


def _streams(spec: dict) -> list[dict]:
    """Two streams crossing at `angle_deg`: `per_stream` vehicles each, `spacing` m apart in
    line, the leader `length` / 2 m before the crossing point `center`; every vehicle flies
    through it to `length` / 2 m beyond, in line as it came (the leader farthest)."""
    center = as_vector(spec.get("center", [0.0, 0.0, 20.0]), "fleet.streams.center", 3)
    per = int(spec.get("per_stream", 2))
    spacing = as_positive(spec.get("spacing", 10.0), "fleet.streams.spacing")
    length = as_positive(spec.get("length", 60.0), "fleet.streams.length")
    angle = np.radians(float(spec.get("angle_deg", 90.0)))
    out = []
    for course in (0.0, angle):
        u = np.array([np.cos(course), np.sin(course), 0.0])
        for i in range(per):
            back = length / 2 + i * spacing
            ahead = length / 2 + (per - 1 - i) * spacing
            out.append({"id": f"uav{len(out) + 1}", "position": (center - back * u).tolist(),
                        "goal": (center + ahead * u).tolist()})
    return out


def fleet_from_dict(data: dict, base: Path | None = None, source: str = "") -> FleetScenario:
    """Parse a fleet mapping (see the module docstring)."""
    if not isinstance(data, dict):
        raise InvalidInput(f"fleet file: expected a mapping at the top level, got {type(data).__name__}")
    known = set(SHARED) | {"name", "description", "fleet", "link", "intruders"}
    check_keys(data, known, "fleet file")
    fleet = data.get("fleet")
    if not isinstance(fleet, dict):
        raise InvalidInput("fleet file: expected a `fleet` mapping (vehicles, circle or streams)")
    raw, ids = _vehicles(fleet)
    link_data = data.get("link", {}) or {}
    check_keys(link_data, LinkSettings.__dataclass_fields__, "link")
    link = LinkSettings(**{k: float(v) for k, v in link_data.items()})
    cruise = as_positive(fleet.get("cruise_speed", 4.0), "fleet.cruise_speed")
    coop = fleet.get("cooperation", {}) or {}
    check_keys(coop, ("enabled", "allowance", "link_timeout"), "fleet.cooperation")
    members = _members(data, fleet, raw, ids, link, cruise, base, source)
    others = members[0].scenario.tracks[len(ids) - 1:]
    sim = members[0].scenario.simulation
    return FleetScenario(
        str(data.get("name", "fleet")), str(data.get("description", "")), tuple(members), tuple(others), link,
        as_positive(coop.get("allowance", 0.5), "fleet.cooperation.allowance", allow_zero=True),
        as_positive(coop.get("link_timeout", 1.0), "fleet.cooperation.link_timeout"),
        bool(coop.get("enabled", True)), float(sim.duration),
        as_positive(fleet.get("goal_tolerance", 1.5), "fleet.goal_tolerance"), source)


def _vehicles(fleet: dict) -> tuple[list, list[str]]:
    """The vehicles of the `fleet` mapping's one layout (vehicles, circle or streams) and their
    unique ids."""
    layouts = [k for k in ("vehicles", "circle", "streams") if k in fleet]
    if len(layouts) != 1:
        raise InvalidInput(f"fleet: expected exactly one of vehicles, circle, streams; got {layouts or 'none'}")
    kind = layouts[0]
    raw = fleet[kind] if kind == "vehicles" else (_circle if kind == "circle" else _streams)(fleet[kind])
    if not isinstance(raw, list) or len(raw) < 2:
        raise InvalidInput("fleet.vehicles: expected a list of at least 2 vehicles with id, position and goal")
    ids = [str(v.get("id", f"uav{i + 1}")) for i, v in enumerate(raw)]
    if len(set(ids)) != len(ids):
        raise InvalidInput(f"fleet.vehicles: vehicle ids must be unique, got {ids}")
    return raw, ids


def _members(data: dict, fleet: dict, raw: list, ids: list[str], link: LinkSettings, cruise: float,
             base: Path | None, source: str) -> list:
    """One FleetMember per vehicle: its one-vehicle scenario, the peers as its intruders (at their
    starts, with the link's noise) before the file's own intruders."""
    sigma = fleet.get("sigma", {"position": 0.1, "velocity": 0.05, "attitude": 0.01, "rate": 0.01})
    intruders = list(data.get("intruders", []) or [])
    shared = {k: data[k] for k in SHARED if k in data}
    vehicle = vehicle_of(data, base)
    starts = [as_vector(v.get("position"), f"fleet.vehicles[{i}].position", 3) for i, v in enumerate(raw)]
    goals = [as_vector(v.get("goal"), f"fleet.vehicles[{i}].goal", 3) for i, v in enumerate(raw)]
    members = []
    for i, vid in enumerate(ids):
        heading = goals[i] - starts[i]
        dist = float(np.linalg.norm(heading))
        if dist < 1e-6:
            raise InvalidInput(f"fleet: vehicle {vid} starts at its goal")
        speed = float(raw[i].get("cruise_speed", cruise))
        v0 = float(raw[i].get("start_speed", fleet.get("start_speed", speed)))
        bound = dict(shared.get("control_bound", {}))
        if vehicle.input_level == "acceleration":
            # The bound is centred on the input that holds the cruise velocity toward the goal
            # against drag (the acceleration level's trim), so the committed nominal flies there.
            trim = np.asarray(vehicle.drag) * speed * heading / dist
            bound["center"] = (as_vector(bound.get("center", [0.0, 0.0, 0.0]), "control_bound.center", 3)
                               + trim).tolist()
        peers = [{"id": ids[j], "position": starts[j].tolist(), "velocity": [0.0, 0.0, 0.0],
                  "sigma": {"position": link.position_noise, "velocity": link.velocity_noise},
                  "accel_sigma": link.accel_sigma} for j in range(len(ids)) if j != i]
        one = dict(shared, name=f"{data.get('name', 'fleet')}/{vid}", intruders=peers + intruders,
                   control_bound=bound,
                   ego={"position": starts[i].tolist(), "velocity": (v0 * heading / dist).tolist(), "sigma": sigma,
                        "goal": goals[i].tolist(), "cruise_speed": speed})
        members.append(FleetMember(vid, scenario_from_dict(one, base, f"{source}:{vid}")))
    return members


# Starts and goals of a random fleet at least this far apart (m): two vehicles holding goals
# closer than the separation plus both paddings (model error, allowances, initial sets) cannot
# both be verified there, so such a draw would measure the draw, not the method.
RANDOM_MIN_SPACING = 10.0


def _closest_pair(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    return float(np.min(d[np.triu_indices(len(points), 1)]))


def random_fleet(base: dict, rng: np.random.Generator) -> dict:
    """A random fleet encounter on the keys of `base` (a fleet file's mapping), docs/fleet.md:

    K ~ U{4..8} vehicles near a circle of radius R ~ U(20, 35) m at altitude 20 m (each angle
    jittered by up to a sixth of the spacing, each height by U(-2, 2) m); each flies to the
    opposite side, turned by U(-20, 20) deg, at a common cruise speed U(3, 5) m/s (angles,
    turns and heights redrawn until starts and goals are RANDOM_MIN_SPACING apart); with
    probability 1/2 one non-cooperative drone at U(3, 6) m/s crosses the circle on a random
    course through a point within R/2 of the centre, reaching it when the fleet does (redrawn
    until it starts RANDOM_MIN_SPACING from every vehicle). The flight
    lasts 2 R / cruise + 12 s."""
    data = {k: v for k, v in base.items() if k != "intruders"}
    fleet = dict(base["fleet"])
    for key in ("vehicles", "circle", "streams"):
        fleet.pop(key, None)
    count = int(rng.integers(4, 9))
    radius = float(rng.uniform(20.0, 35.0))
    cruise = float(rng.uniform(3.0, 5.0))
    spacing = 2 * np.pi / count
    phase = rng.uniform(0, 2 * np.pi)
    for _ in range(1000):
        ang = phase + np.arange(count) * spacing + rng.uniform(-1, 1, count) * spacing / 6
        turn = np.radians(rng.uniform(-20.0, 20.0, count))
        z = 20.0 + rng.uniform(-2.0, 2.0, count)
        starts = np.column_stack([radius * np.cos(ang), radius * np.sin(ang), z])
        goals = np.column_stack([radius * np.cos(ang + np.pi + turn), radius * np.sin(ang + np.pi + turn), z])
        if min(_closest_pair(starts), _closest_pair(goals)) >= RANDOM_MIN_SPACING:
            break
    else:  # pragma: no cover - 8 vehicles on the smallest circle are 15 m apart before the jitter
        raise RuntimeError(f"random_fleet: no draw of {count} vehicles on a {radius:.1f} m circle kept "
                           f"{RANDOM_MIN_SPACING} m between starts and goals")
    vehicles = [{"id": f"uav{i + 1}", "position": starts[i].tolist(), "goal": goals[i].tolist()}
                for i in range(count)]
    fleet.update(vehicles=vehicles, cruise_speed=cruise)
    data["fleet"] = fleet
    sim = dict(base.get("simulation", {}))
    sim["duration"] = float(np.ceil(2 * radius / cruise + 12.0))
    data["simulation"] = sim
    if rng.uniform() < 0.5:
        for _ in range(1000):
            speed = float(rng.uniform(3.0, 6.0))
            course = rng.uniform(0, 2 * np.pi)
            through = rng.uniform(0, radius / 2) * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a), 0.0])
            u = np.array([np.cos(course), np.sin(course), 0.0])
            meet = radius / cruise
            start = np.array([0.0, 0.0, 20.0]) + through - u * speed * meet
            # Not born next to a vehicle: a loss at t = 0 cannot be declared in advance.
            if np.min(np.linalg.norm(starts - start, axis=1)) >= RANDOM_MIN_SPACING:
                break
        else:  # pragma: no cover - most courses start the intruder far outside the circle
            raise RuntimeError(f"random_fleet: no intruder course kept {RANDOM_MIN_SPACING} m from every start")
        data["intruders"] = [{"id": "intruder_1", "position": start.tolist(), "velocity": (u * speed).tolist(),
                              "sigma": {"position": 0.3, "velocity": 0.1}, "model": "constant_velocity",
                              "accel_sigma": 0.3}]
    data["name"] = f"{base.get('name', 'fleet')}_random"
    return data
