"""Committed tubes against ORCA on the same fleets, side by side in one run (docs/fleet.md).

For each fleet file: the fleet flown on the core loop (fly_fleet: K vehicles on
reach_ca.core.sim.loop.fly_loop) with committed tubes, the same fleet with
cooperation off (every avoider predicts its peers from their tracks at constant velocity), and
ORCA (RVO2 through `pyrvo`, a bench-only dependency) on the same starts, goals, cruise speed and
sensing noise. ORCA is what it is in its own papers: planar, a velocity command per step, every
agent reciprocating; here each agent runs its own ORCA on what it perceives (its own state, the
others' positions and velocities with the link's noise), and its velocity follows the command
within the fleet's horizontal acceleration bound. Its radius is half the separation.

    .venv/bin/python bench/bench_fleet_orca.py [--fleets F ...] [--figures DIR] [--seed S]

Prints one row per (fleet, method): smallest pairwise distance, losses of separation, the time
until all reach their goals, the mean path length over the straight line, the plans the
independent check did not verify safe (ERROR), and the wall time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from reach_ca.core.sim.fleet import FleetLog, FleetSettings, fly_fleet  # noqa: E402
from reach_ca.core.scenarios.fleet_scenario import load_fleet  # noqa: E402
from reach_ca.figures.flight import fleet_figure  # noqa: E402

DEFAULT_FLEETS = ("config/fleets/swap_4.yaml", "config/fleets/swap_8.yaml", "config/fleets/crossing_streams.yaml")


def orca_fleet(fleet, seed: int = 0, dt: float = 0.1) -> FleetLog:
    """Fly `fleet` with ORCA (see the module docstring); a FleetLog without plans."""
    import pyrvo

    rng = np.random.default_rng(seed)
    link = fleet.link
    sc = [m.scenario for m in fleet.members]
    pos = np.array([s.ego.state[0:2] for s in sc], dtype=float)
    vel = np.array([s.ego.state[3:5] for s in sc], dtype=float)
    goals = np.array([s.goal for s in sc])
    cruise = np.array([s.cruise_speed for s in sc])
    accel = float(min(sc[0].bound_semi_axes[:2]))
    radius = 0.5 * fleet.separation
    steps = int(round(fleet.duration / dt))
    K = len(sc)
    track = np.zeros((K, steps + 1, 3))
    track[:, 0, :2], track[:, :, 2] = pos, goals[:, None, 2]
    for n in range(steps):
        new = np.empty_like(vel)
        for i in range(K):
            sim = pyrvo.RVOSimulator(dt, 30.0, 10, 5.0, 5.0, radius, 1.25 * float(cruise[i]))
            seen_p = pos + rng.normal(size=pos.shape) * link.position_noise
            seen_v = vel + rng.normal(size=vel.shape) * link.velocity_noise
            seen_p[i], seen_v[i] = pos[i], vel[i]
            for j in range(K):
                sim.add_agent(tuple(seen_p[j]))
                sim.set_agent_velocity(j, tuple(seen_v[j]))
                sim.set_agent_pref_velocity(j, tuple(seen_v[j]))
            to_goal = goals[i, :2] - pos[i]
            dist = float(np.linalg.norm(to_goal))
            speed = min(float(cruise[i]), dist)   # slow down over the last metres
            sim.set_agent_pref_velocity(i, tuple(to_goal / max(dist, 1e-9) * speed))
            sim.do_step()
            want = np.array(sim.get_agent_velocity(i).to_tuple())
            change = want - vel[i]
            norm = float(np.linalg.norm(change))
            new[i] = vel[i] + (change if norm <= accel * dt else change * accel * dt / norm)
        pos = pos + dt * 0.5 * (vel + new)
        vel = new
        track[:, n + 1, :2] = pos
    times = np.arange(steps + 1) * dt
    return FleetLog(times, track, np.zeros((0, steps + 1, 3)), goals, [[] for _ in range(K)], fleet.separation,
                    fleet.ids, (), False, fleet.goal_tolerance)


def _row(name: str, method: str, log: FleetLog, wall: float) -> str:
    s = log.summary()
    ratio = np.mean(np.array(s["path_length_m"]) / np.array(s["straight_line_m"]))
    arrived = f"{s['time_all_arrived_s']:.1f}" if s["all_arrived"] else \
        f"({sum(a is not None for a in s['arrival_times_s'])}/{s['vehicles']})"
    unsafe = f"{s['unsafe_plans']}/{s['plans']}" if s["plans"] else "-"
    return (f"{name:18s} {method:24s} {s['smallest_pair_distance_m']:8.2f} {s['losses_of_separation']:7d} "
            f"{arrived:>10s} {ratio:10.3f} {unsafe:>13s} {wall:8.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fleets", nargs="+", default=list(DEFAULT_FLEETS))
    ap.add_argument("--figures", default="out/bench_fleet", metavar="DIR", help="where the figures go")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        import pyrvo  # noqa: F401
    except ImportError:
        print("bench_fleet_orca: pyrvo is not installed (pip install -e '.[bench]')", file=sys.stderr)
        return 2
    out = Path(args.figures)
    print(f"{'fleet':18s} {'method':24s} {'closest':>8s} {'losses':>7s} {'all at (s)':>10s} "
          f"{'path/line':>10s} {'unsafe plans':>13s} {'wall s':>8s}")
    for path in args.fleets:
        fleet = load_fleet(ROOT / path if not Path(path).is_absolute() else path)
        sep = fleet.separation
        runs = [("committed tubes", lambda fleet=fleet: fly_fleet(fleet, FleetSettings(seed=args.seed, cooperate=True))),
                ("constant-velocity peers",
                 lambda fleet=fleet: fly_fleet(fleet, FleetSettings(seed=args.seed, cooperate=False))),
                ("ORCA", lambda fleet=fleet: orca_fleet(fleet, args.seed))]
        for method, fly in runs:
            t0 = time.perf_counter()
            log = fly()
            wall = time.perf_counter() - t0
            print(_row(fleet.name, method, log, wall), flush=True)
            tag = method.split()[0].replace("-", "_").lower()
            fleet_figure(log, out / f"{fleet.name}_{tag}.png", f"{fleet.name} ({method}):",
                         rules_title=None if method != "ORCA" else "ORCA: no plans, no rules (planar, reciprocal)")
        print(f"{'':18s} separation {sep:g} m", flush=True)
    print(f"figures in {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
