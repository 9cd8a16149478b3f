"""Check a vehicle file against flight logs: the share of windows its tube holds.

    reach-ca model-check LOG... --vehicle V [--horizon 5] [--coverage 0.99] [--figure F]

Windows of --horizon seconds slide over the airborne parts of the logs (every --stride s). From
each window's start the vehicle's level model, with its disturbance set W, is flown on the logged
inputs; a window is covered when the logged velocity and (where valid) position stay inside the
predicted tube (the nominal path plus the disturbance's reachable set, plus the logged
estimate's noise at its start and at each sample). Reports the coverage, the error percentiles
and the worst windows (docs/levels.md).

Exit codes: 0 the coverage is at least --coverage; 1 below it, or the logs cannot support a check
(refused: a topic missing, no airborne window as long as the horizon); 2 invalid input (an
unreadable log or vehicle file, a bad option); 3 a reader's optional dependency is missing.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from reach_ca.commands.argtypes import positive_float
from reach_ca.core.base.errors import InvalidInput

__all__ = ["add_arguments", "run", "HELP", "format_check"]

HELP = "check a vehicle file against flight logs: the share of windows inside its tube"
EXIT_COVERED, EXIT_BELOW, EXIT_INVALID, EXIT_MISSING = 0, 1, 2, 3


def _share(text: str) -> float:
    q = float(text)
    if not 0.0 <= q <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}")
    return q


def _noise(text: str) -> tuple:
    try:
        p, v = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected POSITION,VELOCITY (m, m/s), got {text!r}") from exc
    if p < 0 or v < 0:
        raise argparse.ArgumentTypeError(f"expected standard deviations >= 0, got {text!r}")
    return p, v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="flight logs: .ulg, ulog2csv folder or prefix, rosbag2")
    p.add_argument("--vehicle", required=True, metavar="V", help="the vehicle file (e.g. what identify wrote)")
    p.add_argument("--horizon", type=positive_float, default=5.0, metavar="S", help="window length, s (default 5)")
    p.add_argument("--stride", type=positive_float, default=1.0, metavar="S", help="window spacing, s (default 1)")
    p.add_argument("--coverage", type=_share, default=0.99,
                   help="the share of windows that must be covered for exit 0 (default 0.99)")
    p.add_argument("--noise", type=_noise, default=None, metavar="P,V",
                   help="the logged estimate's standard deviations, m and m/s (default: measured from each log)")
    p.add_argument("--rate", type=positive_float, default=None, metavar="HZ", help="resampling rate (default: as identify)")
    p.add_argument("--figure", metavar="FILE", help="also write the figure (PNG)")
    p.add_argument("--worst", type=int, default=5, metavar="N", help="list the N worst windows (default 5)")


def format_check(check, coverage: float, worst: int = 5) -> str:
    v, p = check.percentiles("v_error"), check.percentiles("p_error")
    n = len(check.windows)
    inside = sum(w.inside for w in check.windows)
    lines = [
        f"reach-ca model-check: {n} windows of {check.horizon:g} s",
        f"  covered            {inside} of {n} = {100 * check.coverage:.2f} % (stated {100 * coverage:g} %): "
        + ("OK" if check.coverage >= coverage else "BELOW"),
        "  velocity error     " + ", ".join(f"p{q} {x:.3f}" for q, x in v.items()) + " m/s (largest over each window)",
        "  position error     " + ", ".join(f"p{q} {x:.3f}" for q, x in p.items()) + " m",
        "  noise allowed      " + "; ".join(f"{a:.3g} m, {b:.3g} m/s" for a, b in check.noise),
        "  worst windows      (l'e / rho(l): inside at <= 1)",
    ]
    for w in check.worst(worst):
        lines.append(f"    {w.source}  t = {w.start:8.2f} s  velocity {w.ratio_v:6.3f} ({w.v_error:.3f} m/s)  "
                     f"position {w.ratio_p:6.3f} ({w.p_error:.3f} m)  {'inside' if w.inside else 'OUTSIDE'}")
    return "\n".join(lines)


def _vehicle(path: str):
    from reach_ca.core.dynamics.models import Vehicle
    try:
        return Vehicle.from_dict(yaml.safe_load(Path(path).read_text()))
    except OSError as exc:
        raise InvalidInput(f"--vehicle {path}: cannot read ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise InvalidInput(f"--vehicle {path}: not YAML ({exc})") from exc


def run(args) -> int:
    from reach_ca.commands.identify import load_series
    from reach_ca.core.identify.series import LogRefused
    from reach_ca.core.identify.windows import model_check

    vehicle = _vehicle(args.vehicle)
    try:
        series = load_series(args.logs, vehicle.input_level, args.rate)
        check = model_check(series, vehicle, args.horizon, args.stride, noise=args.noise)
    except LogRefused as exc:
        print(f"refused: {exc}", file=sys.stderr)
        return EXIT_BELOW
    except ModuleNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_MISSING
    print(format_check(check, args.coverage, args.worst))
    if args.figure:
        from reach_ca.figures.identify import model_check_figure
        print(f"wrote {model_check_figure(check, args.figure, args.coverage)}")
    return EXIT_COVERED if check.coverage >= args.coverage else EXIT_BELOW
