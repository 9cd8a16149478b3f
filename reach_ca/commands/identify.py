"""Identify a vehicle file from flight logs: inner loop, thrust, drag and the disturbance set.

    reach-ca identify LOG... --level attitude|acceleration --out vehicle.yaml [--figure F]

LOG: a PX4 ULog file (.ulg; needs pyulog), a folder or prefix of the CSV files pyulog's ulog2csv
writes, or a rosbag2 recording of this package's topics (a directory with metadata.yaml, or its
.mcap). Fits on the airborne parts only (docs/levels.md, "From your flight logs to a vehicle
file"); what the logs do not tell (inertia, the simulated flight controller) comes from --base.

Exit codes: 0 the vehicle file was written; 1 refused: the logs cannot support an identification
(a topic missing, never airborne, too short), nothing written; 2 invalid input (an unreadable or
corrupt file, a bad option), nothing written; 3 a reader's optional dependency is missing
(pyulog for .ulg).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np
import yaml

from reach_ca.commands.argtypes import positive_float
from reach_ca.core.base.errors import InvalidInput

__all__ = ["add_arguments", "run", "HELP", "load_series", "write_vehicle_file", "DEFAULT_BASE"]

HELP = "identify a vehicle file (inner loop, drag, disturbance set) from flight logs"
DEFAULT_BASE = Path(__file__).resolve().parents[2] / "config" / "vehicles" / "small_quad.yaml"
EXIT_WRITTEN, EXIT_REFUSED, EXIT_INVALID, EXIT_MISSING = 0, 1, 2, 3


def _quantile(text: str) -> float:
    q = float(text)
    if not 0.0 < q <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in (0, 1], got {text!r}")
    return q


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="flight logs: .ulg, ulog2csv folder or prefix, rosbag2")
    p.add_argument("--level", choices=("attitude", "acceleration"), default="attitude",
                   help="the input level to identify (default attitude)")
    p.add_argument("--out", required=True, metavar="FILE", help="the vehicle file (YAML) to write")
    p.add_argument("--figure", metavar="FILE", help="also write the figure (fits, residuals, window errors; PNG)")
    p.add_argument("--order", type=int, choices=(1, 2), default=1,
                   help="attitude loop: 1 (tau, gain) or 2 (omega_n, zeta, gain) (default 1)")
    p.add_argument("--quantile", type=_quantile, default=0.99,
                   help="the share of windows the disturbance bound holds (default 0.99)")
    p.add_argument("--bound-window", type=positive_float, default=1.0, metavar="S",
                   help="shortest window of the disturbance bound, seconds (default 1)")
    p.add_argument("--horizon", type=positive_float, default=5.0, metavar="S",
                   help="the longest window the bound must hold over: the tube's horizon (default 5)")
    p.add_argument("--base", default=str(DEFAULT_BASE), metavar="VEHICLE",
                   help="vehicle file for what logs do not tell: inertia, flight controller (default small_quad)")
    p.add_argument("--mass", type=positive_float, default=None, metavar="KG",
                   help="the mass, for logs with normalised thrust (PX4); default the base's")
    p.add_argument("--name", default=None, help="the vehicle's name (default: the output file's stem)")
    p.add_argument("--rate", type=positive_float, default=None, metavar="HZ",
                   help="resampling rate (default: the slowest needed topic's, 10 to 100 Hz)")
    p.add_argument("--translation-fit", choices=("least-squares", "filter-error"), default="least-squares",
                   help="thrust and drag: least squares on velocity increments (steady air) or the filter error method "
                        "(a Kalman filter on a disturbance state: for logs flown in gusts) (default least-squares)")
    p.add_argument("--min-airborne", type=positive_float, default=20.0, metavar="S",
                   help="refuse logs with less usable airborne time (default 20)")


def load_series(paths, level: str, rate: float | None = None):
    """Each log read and aligned on one clock (the first log's rate for all, so they pool)."""
    from reach_ca.core.identify.series import align
    from reach_ca.logs import read_log

    out = []
    for path in paths:
        streams = read_log(path)
        out.append(align(streams, level, rate=rate if not out else 1.0 / out[0].dt))
    return out


def _load_base(path: str):
    from reach_ca.core.dynamics.models import Vehicle
    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise InvalidInput(f"--base {path}: cannot read the vehicle file ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise InvalidInput(f"--base {path}: not YAML ({exc})") from exc
    return Vehicle.from_dict(data)


def write_vehicle_file(identified, out: Path, sources) -> None:
    """The vehicle file with a comment on where each value came from, written whole or not at all."""
    from reach_ca.core.identify.vehicle import vehicle_to_dict
    data = vehicle_to_dict(identified.vehicle)
    lines = ["# Identified by `reach-ca identify` from:"] + [f"#   {s}" for s in sources]
    for src in identified.identification.sources:
        lines += textwrap.wrap(f"read {src}", width=98, initial_indent="#   ", subsequent_indent="#     ")
    lines.append("")
    for key, value in data.items():
        note = identified.provenance.get(key)
        if note:
            lines += textwrap.wrap(f"{key}: {note}", width=98, initial_indent="# ", subsequent_indent="#   ")
        flow = None if isinstance(value, (dict, list)) else False
        lines.append(yaml.safe_dump({key: value}, default_flow_style=flow, sort_keys=False, width=110).rstrip())
    text = "\n".join(lines) + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, out)


def summary(identified) -> str:
    v, ident = identified.vehicle, identified.identification
    tr = ident.translation
    lines = [f"reach-ca identify: {ident.airborne_s:.1f} s airborne in {ident.segments} segments, level {v.input_level}"]
    for f in ident.loops:
        extra = f", omega_n {f.omega_n:.3f} rad/s, zeta {f.zeta:.3f}" if f.order == 2 else ""
        lines.append(f"  inner loop {f.axis:<6} tau {f.tau:.4f} s, gain {f.gain:.4f}{extra}, offset {f.offset:+.4f}, "
                     f"rms {f.rms:.3g} ({100 * f.explained:.1f} % explained)")
    lines += [f"  thrust scale       {tr.thrust_scale:.4g} ({'1/kg' if ident.thrust_unit == 'N' else 'm/s^2 per unit'})"
              f", thrust-direction gain {tr.direction_gain[0]:.4f}, {tr.direction_gain[1]:.4f}",
              f"  drag               {', '.join(f'{d:.4f}' for d in tr.drag)} 1/s (x, y, z world)",
              f"  steady accel       {', '.join(f'{c:+.4f}' for c in tr.bias)} m/s^2",
              f"  disturbance        centre {', '.join(f'{c:+.4f}' for c in v.disturbance.center)} m/s^2, bound "
              f"{', '.join(f'{b:.4f}' for b in np.sqrt(np.diag(v.disturbance.shape)))} m/s^2 at quantile "
              f"{v.disturbance.quantile:g}"]
    return "\n".join(lines)


def run(args) -> int:
    from reach_ca.core.identify.identify import IdentifyOptions
    from reach_ca.core.identify.series import LogRefused
    from reach_ca.core.identify.vehicle import identify_vehicle

    out = Path(args.out)
    try:
        base = _load_base(args.base)
        series = load_series(args.logs, args.level, args.rate)
        opts = IdentifyOptions(level=args.level, order=args.order, quantile=args.quantile,
                               bound_window=args.bound_window, min_airborne=args.min_airborne,
                               translation=args.translation_fit)
        identified = identify_vehicle(series, opts, base, args.mass, args.name or out.stem, args.horizon)
    except LogRefused as exc:
        print(f"refused: {exc}; nothing written", file=sys.stderr)
        return EXIT_REFUSED
    except ModuleNotFoundError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_MISSING
    print(summary(identified))
    write_vehicle_file(identified, out, args.logs)
    print(f"wrote {out}")
    if args.figure:
        from reach_ca.figures.identify import identify_figure
        print(f"wrote {identify_figure(identified, series, args.figure)}")
    return EXIT_WRITTEN
