#!/usr/bin/env python
"""How far vehicles leave a constant-velocity prediction over 1 to 5 s, from the data this
machine has, and the acceleration bound that covers it at a stated quantile (docs/math.md
section 17, "Intruder prediction from data").

Sources (each a set of true position and velocity histories, sampled every 0.05 s):
- rotorpy missions: rotorpy's Hummingbird (its own SE(3) controller and rotor aerodynamics)
  flying a mission path (MissionPath: straight legs of 30 to 80 m at a constant 3 to 8 m/s,
  coordinated turns of up to `--turn` degrees at `--lateral` m/s^2), in a steady wind of up to 3 m/s with low-altitude
  Dryden gusts (vertical intensity 0.5 to 1.5 m/s; core.sim.gusts, since rotorpy's own Dryden
  model needs torch): a drone on a mission;
- the package's avoiding drones: the ego of the realistic encounters flown in the core loop with
  the avoider on (`--package`; slow): a cooperative peer's track while it avoids;
- the package's simulated intruders fly constant velocity by construction (core.sim.world): a
  deviation of zero, not measured.

For every sample moving faster than 1 m/s and each look-ahead h (1 to 5 s), the deviation
|p(t + h) - p(t) - v(t) h| from the true state (the track's own error is the initial set's, not
the acceleration bound's). Printed per source: the median, p95, p99 and p99.7 deviation per h,
the acceleration a_q = max_h 2 d_q(h) / h^2 whose constant-acceleration displacement covers the
q-quantile at every h, and the share of samples the realistic scenarios' bound (0.3 m/s^2:
0.5 0.3 h^2) covers. Then the confidence: the 6-dimensional kappa of the initial set against
bounding position and velocity separately (each at half the miss probability, a union bound)
and against the kappa that keeps the position inside its per-time ellipsoid at every time of the
horizon at once (Monte Carlo), for the realistic track (0.5 m, 0.2 m/s one sigma).

Run: .venv/bin/python bench/bench_prediction.py [--flights 12] [--duration 60] [--turn 90] [--lateral 2]
                                                [--package] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy.stats import chi2

H = np.arange(1, 6, dtype=float)              # s: the look-aheads
QUANTILES = (0.5, 0.95, 0.99, 0.997)
STEP = 0.05                                   # s between samples


class MissionPath:
    """A mission as a flight stack flies it: straight legs at a constant cruise speed, joined by
    coordinated turns at a constant lateral acceleration (heading rate a_lat / v), sampled every
    0.01 s; `update(t)` gives rotorpy's flat outputs (position, velocity, acceleration)."""

    def __init__(self, rng, speed: float, duration: float, turn_deg: float, a_lat: float, dt: float = 0.01):
        n = int(round(duration / dt)) + 1
        rate = np.zeros(n)
        i = int(rng.uniform(3.0, 8.0) / dt)
        while i < n and turn_deg > 0 and a_lat > 0:   # a turn, then a leg of 30 to 80 m
            turn = np.deg2rad(rng.uniform(-turn_deg, turn_deg))
            k = int(abs(turn) * speed / a_lat / dt)
            rate[i:i + k] = np.sign(turn) * a_lat / speed
            i += k + int(rng.uniform(30.0, 80.0) / speed / dt)
        heading = rng.uniform(-np.pi, np.pi) + np.cumsum(rate) * dt
        self.v = speed * np.stack([np.cos(heading), np.sin(heading), np.zeros(n)], axis=1)
        self.a = speed * rate[:, None] * np.stack([-np.sin(heading), np.cos(heading), np.zeros(n)], axis=1)
        self.x = np.array([0.0, 0.0, 20.0]) + np.cumsum(self.v, axis=0) * dt - self.v[0] * dt
        self.dt, self.n = dt, n

    def update(self, t: float) -> dict:
        i = min(int(round(t / self.dt)), self.n - 1)
        return {"x": self.x[i], "x_dot": self.v[i], "x_ddot": self.a[i], "x_dddot": np.zeros(3),
                "x_ddddot": np.zeros(3), "yaw": 0.0, "yaw_dot": 0.0, "yaw_ddot": 0.0}


def rotorpy_mission(rng, duration: float, turn_deg: float, a_lat: float) -> tuple[np.ndarray, np.ndarray]:
    """One mission flight: times (T,) s and states (T, 6) (position, velocity), true."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    from reach_ca.core.sim.gusts import GustField, low_altitude

    speed = rng.uniform(3.0, 8.0)
    dt = 0.01
    traj = MissionPath(rng, speed, duration + 1.0, turn_deg, a_lat, dt)
    mean = rng.uniform(-1, 1, 3) * np.array([3.0, 3.0, 0.5])
    gust = GustField(low_altitude(rng.uniform(0.5, 1.5), 20.0, speed), int(rng.integers(1 << 31)))
    state = {"x": traj.x[0].copy(), "v": traj.v[0].copy(), "q": np.array([0, 0, 0, 1.0]),
             "w": np.zeros(3), "wind": np.zeros(3),
             "rotor_speeds": np.full(4, np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"])))}
    vehicle, control = Multirotor(quad_params, state), SE3Control(quad_params)
    every = int(round(STEP / dt))
    times, out = [], []
    for i in range(int(round(duration / dt)) + 1):
        t = i * dt
        if i % every == 0:
            times.append(t)
            out.append(np.r_[state["x"], state["v"]])
        state["wind"] = mean + gust.gust()
        gust.step(dt)
        state = vehicle.step(state, control.update(t, state, traj.update(t)), dt)
    # The first 3 s settle the controller onto the path (it starts level, the path does not).
    keep = np.array(times) >= 3.0
    return np.array(times)[keep], np.array(out)[keep]


def package_flights(duration: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The ego of the realistic encounters with the avoider on (core loop): (times, states)."""
    from reach_ca.core.scenarios.scenario import load_scenario
    from reach_ca.core.sim.closed_loop import FlightSettings, fly
    root = Path(__file__).resolve().parent.parent / "config" / "scenarios"
    out = []
    for name in ("realistic_head_on", "realistic_crossing", "realistic_overtaking", "realistic_two_intruders"):
        log = fly(load_scenario(root / f"{name}.yaml"), FlightSettings(duration=duration))
        v = np.gradient(log.ego, log.times, axis=0)
        every = max(1, int(round(STEP / np.diff(log.times).mean())))
        out.append((log.times[::every], np.c_[log.ego, v][::every]))
    return out


def deviations(times: np.ndarray, states: np.ndarray) -> dict:
    """h -> (K,) the deviations from constant velocity over h from every sample moving > 1 m/s."""
    out = {}
    for h in H:
        k = int(round(h / STEP))
        start, end = states[:-k], states[k:]
        moving = np.linalg.norm(start[:, 3:6], axis=1) > 1.0
        d = np.linalg.norm(end[:, 0:3] - start[:, 0:3] - h * start[:, 3:6], axis=1)
        out[h] = d[moving]
    return out


def summary(flights: list, bound: float = 0.3) -> dict:
    per_h = {h: np.concatenate([deviations(t, s)[h] for t, s in flights]) for h in H}
    rows = {f"{h:g}": {f"q{q}": float(np.quantile(per_h[h], q)) for q in QUANTILES} |
            {"count": int(per_h[h].size), "covered_by_0.3": float(np.mean(per_h[h] <= 0.5 * bound * h ** 2))}
            for h in H}
    accel = {f"q{q}": float(max(2 * np.quantile(per_h[h], q) / h ** 2 for h in H)) for q in QUANTILES}
    return {"per_horizon": rows, "acceleration_bound": accel}


def confidence(sp: float = 0.5, sv: float = 0.2, horizon: float = 5.0, conf: float = 0.997, n: int = 200_000,
               seed: int = 0) -> dict:
    """The initial set's share of the tube's half-width (m) along one axis at h, three ways."""
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(n, 3)) * sp, rng.normal(size=(n, 3)) * sv
    worst = np.zeros(n)
    for t in np.linspace(0.0, horizon, 101):
        worst = np.maximum(worst, ((a + b * t) ** 2).sum(1) / (sp ** 2 + sv ** 2 * t ** 2))
    k6 = float(np.sqrt(chi2.ppf(conf, 6)))
    k3 = float(np.sqrt(chi2.ppf(1 - (1 - conf) / 2, 3)))
    kt = float(np.sqrt(np.quantile(worst, conf)))
    return {"kappa_6d": k6, "kappa_separate_3d_each": k3, "kappa_all_times": kt,
            "half_width_m": {f"{h:g}": {"joint_6d": k6 * np.hypot(sp, sv * h), "separate": k3 * (sp + sv * h),
                                        "all_times": kt * np.hypot(sp, sv * h)} for h in np.r_[0.0, H]}}


def show(name: str, s: dict) -> None:
    print(f"{name}: deviation from constant velocity (m) over h, from the true state")
    for h, r in s["per_horizon"].items():
        print(f"  h = {h} s  median {r['q0.5']:6.2f}  p95 {r['q0.95']:6.2f}  p99 {r['q0.99']:6.2f}  "
              f"p99.7 {r['q0.997']:6.2f}  (n = {r['count']}; 0.3 m/s^2 covers {100 * r['covered_by_0.3']:.1f} %)")
    print("  acceleration bound covering the quantile at every h: " +
          ", ".join(f"{k} {v:.2f} m/s^2" for k, v in s["acceleration_bound"].items()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--turn", type=float, default=90.0)
    ap.add_argument("--lateral", type=float, default=2.0, help="m/s^2 of the turns' lateral acceleration")
    ap.add_argument("--package", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default="")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    result = {"rotorpy_missions": summary([rotorpy_mission(rng, args.duration, args.turn, args.lateral)
                                           for _ in range(args.flights)])}
    show(f"rotorpy missions ({args.flights} x {args.duration:g} s, turns up to {args.turn:g} deg at {args.lateral:g} m/s^2)",
         result["rotorpy_missions"])
    if args.package:
        result["package_avoiding"] = summary(package_flights(40.0))
        show("the package's avoiding egos (four realistic encounters, 40 s)", result["package_avoiding"])
    c = result["confidence"] = confidence()
    print(f"initial set (track 0.5 m, 0.2 m/s, 0.997): kappa 6-D {c['kappa_6d']:.3f}, separate 3-D each "
          f"{c['kappa_separate_3d_each']:.3f}, all times of 5 s at once {c['kappa_all_times']:.3f}")
    for h, w in c["half_width_m"].items():
        print(f"  h = {h} s  half-width joint {w['joint_6d']:.2f} m, separate {w['separate']:.2f} m, "
              f"all-times {w['all_times']:.2f} m")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
