"""Logs the identification did not make, and what `reach-ca identify` and `model-check` give on them.

    .venv/bin/python tools/identify_logs.py [--out out/identify] [--no-rotorpy] [--gusts SIGMA]

Writes, as ulog2csv CSV files (PX4 topic names, NED, normalised thrust):
- sim1, sim3: the package's airframe (small_quad) in a steady wind (3, -1, 0) m/s, 120 s each,
  different seeds; sim2: the same in a wind (-2, 4, 0) m/s; Dryden gusts of --gusts sigma on
  top (core.sim.gusts, low altitude), identified then by the filter error method;
- rp0, rp1: rotorpy's Hummingbird (the `rotorpy` extra) in a wind (2, 1, 0) m/s, 70 s each;
then identifies sim1 and rp0 and model-checks each identified file on its own log and the others,
printing the fits beside the truth (docs/levels.md, "From your flight logs to a vehicle file").
Several minutes on a shared 2-core machine: not a benchmark of `make bench`.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _gust(sigma: float, wind, duration: float, seed: int):
    """Dryden gusts (core.sim.gusts, MIL-HDBK-1797 low altitude at 20 m, airspeed 5 m/s, the
    mean-wind frame along the wind) as a function of time at the flight's physics rate."""
    if sigma <= 0:
        return None
    import math

    from reach_ca.core.sim.gusts import GustField, low_altitude
    h = 1.0 / 200.0
    field = GustField(low_altitude(sigma, 20.0, 5.0, math.atan2(wind[1], wind[0])), seed)
    samples = []
    for _ in range(int(duration / h) + 2):
        samples.append(field.gust())
        field.step(h)
    return lambda t: samples[int(round(t / h))]


def _sim_logs(out: Path, sigma: float) -> None:
    from reach_ca.core.dynamics.models import Vehicle
    from reach_ca.core.sim.flightlog import LogFlight, fly_log
    from reach_ca.logs.csvlog import write_px4_csv
    from reach_ca.logs.px4 import px4_topics
    vehicle = Vehicle.from_dict(yaml.safe_load((ROOT / "config/vehicles/small_quad.yaml").read_text()))
    for name, seed, wind in (("sim1", 1, (3.0, -1.0, 0.0)), ("sim3", 3, (3.0, -1.0, 0.0)), ("sim2", 2, (-2.0, 4.0, 0.0))):
        if (out / name).is_dir():
            continue
        logs = fly_log(vehicle, LogFlight(duration=120.0, wind=wind, gust=_gust(sigma, wind, 120.0, seed)), seed=seed)
        write_px4_csv(px4_topics(logs, vehicle.controller.max_thrust), out / name / name)
        print(f"wrote {out / name} (wind {wind} m/s)")


def _rotorpy_logs(out: Path) -> dict:
    from reach_ca.logs.csvlog import write_px4_csv
    from reach_ca.logs.px4 import px4_topics
    from reach_ca.logs.rotorpy_log import fly_rotorpy, rotorpy_truth
    truth = {}
    for seed in (0, 1):
        logs, samples = fly_rotorpy(70.0, wind=(2.0, 1.0, 0.0), seed=seed)
        truth = rotorpy_truth(samples)
        write_px4_csv(px4_topics(logs, truth["max_thrust"]), out / f"rp{seed}" / f"rp{seed}")
        print(f"wrote {out / f'rp{seed}'}; truth: tau {truth['tau']:.4f} s, drag "
              f"{', '.join(f'{d:.4f}' for d in truth['drag'])} 1/s")
    return truth


def main(argv=None) -> int:
    from reach_ca.commands.cli import main as cli
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default=str(ROOT / "out" / "identify"))
    p.add_argument("--no-rotorpy", action="store_true")
    p.add_argument("--gusts", type=float, default=1.5, metavar="SIGMA",
                   help="Dryden gust intensity on the sim's wind, m/s (default 1.5; 0: steady wind only)")
    args = p.parse_args(argv)
    out = Path(args.out)
    _sim_logs(out, args.gusts)
    print(f"gusts: {args.gusts:g} m/s sigma")
    print("truth (sim): omega_n = sqrt(attitude_p rate_p) = 9.487 rad/s, zeta = rate_p / (2 omega_n) = 1.054, "
          "tau = 2 zeta / omega_n = 1 / attitude_p = 0.2222 s, drag 0.4, 0.4, 0.2 1/s, wind (3, -1, 0) m/s")
    # Order 1 for its tau, order 2 (the airframe's loop is second order: attitude P, rate P) for the file checked.
    # In gusts least squares on the increments is biased: the filter error method there.
    fit = ["--translation-fit", "filter-error" if args.gusts > 0 else "least-squares"]
    cli(["identify", str(out / "sim1"), "--out", str(out / "sim_order1.yaml")] + fit)
    cli(["identify", str(out / "sim1"), "--order", "2", "--out", str(out / "sim.yaml"), "--figure",
         str(out / "sim_identify.png")] + fit)
    for log in ("sim1", "sim3", "sim2"):
        cli(["model-check", str(out / log), "--vehicle", str(out / "sim.yaml"), "--figure", str(out / f"{log}_check.png")])
    if args.no_rotorpy or importlib.util.find_spec("rotorpy") is None:
        print("rotorpy: left out (--no-rotorpy, or not installed: pip install -e '.[rotorpy]')")
        return 0
    _rotorpy_logs(out)
    cli(["identify", str(out / "rp0"), "--out", str(out / "rotorpy_order1.yaml"), "--mass", "0.5"])
    cli(["identify", str(out / "rp0"), "--order", "2", "--out", str(out / "rotorpy.yaml"), "--mass", "0.5",
         "--figure", str(out / "rp_identify.png")])
    for log in ("rp0", "rp1"):
        cli(["model-check", str(out / log), "--vehicle", str(out / "rotorpy.yaml"), "--figure",
             str(out / f"{log}_check.png")])
    return 0


if __name__ == "__main__":
    sys.exit(main())
